//! Machine kinematics, design profiles, cut/fill and utility clearance.
//!
//! So far only the bucket linkage is here (issue 4):
//!
//! - [`linkage`]: the bucket cylinder and four-bar linkage in the stick's plane, from cylinder
//!   stroke to bucket angle (with its analytic derivative, so potentiometer noise can be
//!   propagated) and to teeth positions in the stick frame; plus [`linkage::PotentiometerMap`],
//!   a least-squares polynomial calibration from a potentiometer reading to bucket angle.
//!
//! Design profiles, cut/fill and utility clearance come with issue 5; nothing here pretends to
//! compute them yet.

pub mod linkage;
