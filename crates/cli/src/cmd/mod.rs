//! One module per subcommand.

pub mod reconstruct;
