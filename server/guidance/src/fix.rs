//! The per-frame guidance result (issue 5): being built.
