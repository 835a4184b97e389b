#![doc = include_str!("../README.md")]
//!
//! # Modules
//! - [`solver`]: the inverse-kinematics math over glam, with no ECS: chains, skeletons, the
//!   Jacobian, the least-squares methods, limits and the solve loop.

pub mod solver;
