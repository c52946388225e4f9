//! `torl`: one binary for the whole method. `torl run` runs episodes in the latch-box world or on the
//! Piper (`--backend piper`, real or `--piper-emulator`); `torl piper check` brings the arm up without
//! moving it; `torl bench sim` / `torl bench piper` measure the simulator and the driver. Each
//! subcommand lives in its own module under `cli/`.
// The binary's doc comments are its `--help` text (clap), written for a terminal: `<stage>` and
// `[shifts]` there are literal, not HTML or intra-doc links.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

mod cli;

use clap::Parser;

fn main() {
    if let Err(e) = cli::Cli::parse().run() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
