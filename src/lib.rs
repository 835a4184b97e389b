//! Iterative Jacobian inverse kinematics for Bevy.
#![doc = "See [`solver`]."]

pub mod solver;
