//! The `tandem` command-line tool.
#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use tandem_cli::config::{DEFAULT_RIG, RigConfig};

/// Teleoperate a mobile manipulator and a free-flying camera from one haptic device.
#[derive(Debug, Parser)]
#[command(name = "tandem", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Rig configuration files.
    #[command(subcommand)]
    Config(ConfigCommand),
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
    /// Print the embedded default rig configuration (simulated devices everywhere).
    PrintDefault,
    /// Parse and validate a rig configuration file.
    Check {
        /// The TOML file.
        file: PathBuf,
        /// Also build the simulated devices it describes (reads recordings, checks layouts).
        #[arg(long)]
        build: bool,
    },
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Config(ConfigCommand::PrintDefault) => {
            print!("{DEFAULT_RIG}");
            Ok(())
        }
        Command::Config(ConfigCommand::Check { file, build }) => {
            let config = RigConfig::load(&file)?;
            if build {
                config
                    .build_sim()
                    .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
            }
            println!("{}: ok: {}", file.display(), config.summary());
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            for cause in error.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}
