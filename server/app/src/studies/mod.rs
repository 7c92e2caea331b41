//! The built-in uncertainty studies of `digsight predict --study` (paper 3.3.2 and
//! `shared/scenes/prototype.md`), and what they are made of.
//!
//! | module | holds |
//! | --- | --- |
//! | [`single_camera`] | the paper's single-camera single-marker study and its verdict |
//! | [`prototype`] | the two-camera cab cluster, layouts A and B and their variants |
//! | [`geometry`] | whether a tag is in view, angles between directions |
//! | [`fit`] | log-log slopes (growth exponents) |
//! | [`rng`] | the seeded random numbers of the random poses |
//! | [`report`] | what a study hands back: text, tables and plots, printed or written |
//! | [`table`], [`plot`] | a table as text and CSV; a line plot as SVG |

pub mod fit;
pub mod geometry;
pub mod plot;
pub mod prototype;
pub mod report;
pub mod rng;
pub mod single_camera;
pub mod table;
