//! Machine kinematics, design profiles, cut/fill and utility clearance.
//!
//! Empty on purpose: this crate is laid out so the workspace has its final shape, and gets its
//! content with the guidance issue. Nothing here pretends to compute anything yet.
