//! Machine kinematics (issue 5): being built.
