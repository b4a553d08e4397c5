//! Runs the control-quality study without the full CLI:
//! `cargo run --release -p supervisor --example study -- --sweeps --out study.md`
//! (`supervisor study` runs the same function). Uses the embedded default configuration, or
//! the TOML file given with `--config FILE`.

use clap::Parser;

#[derive(Debug, Parser)]
struct Cli {
    /// Configuration file (TOML, on top of the embedded defaults).
    #[arg(long, value_name = "FILE")]
    config: Option<std::path::PathBuf>,
    #[command(flatten)]
    study: supervisor::cli::ArgsStudy,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let cfg = match &cli.config {
        Some(p) => delta_core::config::StackConfig::from_file(p)?,
        None => delta_core::config::StackConfig::default(),
    };
    let result = supervisor::tools::study::run(&cli.study, &cfg);
    if let Err(e) = &result {
        eprintln!("study: {e}");
    }
    std::process::exit(i32::from(supervisor::outcome::exit_code(&result)));
}
