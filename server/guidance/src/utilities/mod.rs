//! Buried utilities and clearance (issue 5): being built.
