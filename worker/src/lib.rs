//! The worker: the command-line tools that run the model on this machine ([`cli`]) and
//! the loop that pulls batches from a coordinator ([`runner`]).

#![warn(missing_docs)]

pub mod cli;
pub mod client;
pub mod runner;
