//! The application without a GPU or a peer: the config file, the closed
//! loop on the simulated head, world-lock figures, the bench table and the
//! `gazexr` binary as a user runs it (sim, replay, config, help).

mod bench_table;
mod cli;
mod closed_loop;
mod config;
mod head_motion;
mod sim_head;
mod world_lock;
