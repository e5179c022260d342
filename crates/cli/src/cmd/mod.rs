//! One module per subcommand.

pub mod reconstruct;

pub mod batch;
pub mod common;
pub mod doctor;
pub mod eval;
pub mod generate;
pub mod health;
pub mod margin;
pub mod model;
pub mod render;
pub mod serve;
