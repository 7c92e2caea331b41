//! Design surfaces and trench profiles (issue 5): being built.
