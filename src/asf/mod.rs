//! Acclaim ASF skeletons and AMC motions (feature `asf`, on by default).
//!
//! The format the CMU motion-capture database uses states per bone exactly what this crate works
//! with: rotation channels (`dof rx ry rz`) and their `limits`. [`AsfSkeleton::parse`] and
//! [`AmcMotion::parse`] are plain Rust (no ECS, usable in tools); [`spawn_asf_skeleton`] turns a
//! skeleton into entities with [`Bone`](crate::components::Bone)s that carry the file's limits,
//! and [`AmcPlayback`] plays a motion under IK like a glTF clip.
//!
//! ```
//! use bevy_jacobian_ik::asf::{AmcMotion, AsfSkeleton};
//!
//! let asf = "\
//! :units
//!   length 1.0
//!   angle deg
//! :root
//!   order TX TY TZ RX RY RZ
//!   axis XYZ
//!   position 0 0 0
//!   orientation 0 0 0
//! :bonedata
//!   begin
//!     name upperarm
//!     direction 1 0 0
//!     length 11.8
//!     axis 0 0 0 XYZ
//!     dof rx ry rz
//!     limits (-90 90) (-90 90) (-90 90)
//!   end
//! :hierarchy
//!   begin
//!     root upperarm
//!   end
//! ";
//! let skeleton = AsfSkeleton::parse(asf)?;
//! assert_eq!(skeleton.bones()[0].limits[0], (-90f32.to_radians(), 90f32.to_radians()));
//! let motion = AmcMotion::parse(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nupperarm 0 0 45\n", &skeleton)?;
//! assert_eq!(motion.frames().len(), 1);
//!
//! // A wrong value count is reported with its line.
//! let error = AmcMotion::parse("1\nupperarm 0 45\n", &skeleton).unwrap_err();
//! assert_eq!(error.to_string(), "line 2: expected 3 values after `upperarm`, found 2");
//! # Ok::<(), bevy_jacobian_ik::asf::AsfError>(())
//! ```

mod parse;
mod spawn;

use bevy::app::AnimationSystems;
use bevy::prelude::*;

pub use parse::{
    AmcFrame, AmcMotion, AngleUnit, AsfBone, AsfChannel, AsfError, AsfRoot, AsfSkeleton, AsfUnits, AxisOrder,
    channel_angles, channel_translation,
};
pub use spawn::{AmcPlayback, AsfJoint, AsfSkeletonRoot, AsfSpawnSettings, spawn_asf_skeleton};

use crate::plugin::IkSystems;

/// Registers AMC playback: it runs in `PostUpdate` after Bevy's animation and before IK.
pub(crate) fn plugin(app: &mut App) {
    app.register_type::<AsfJoint>()
        .register_type::<AsfSkeletonRoot>()
        .register_type::<AmcPlayback>()
        .add_systems(PostUpdate, spawn::play_amc.after(AnimationSystems).before(IkSystems::Prepare));
}
