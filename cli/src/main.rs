//! The `tandem` command-line tool.
#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use tandem_cli::kin;
use tandem_controller::clik::Pseudoinverse;
use tandem_rig::{DEFAULT_RIG, RigConfig};

mod args;
mod base;
mod canopen;
mod drone;
mod ecat;
mod faults;
mod fri;
mod haptic;
mod out;
mod run;
mod sim;
mod term;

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
    /// Kinematics of the configured robot, as JSON: check a robot's calibration.
    #[command(subcommand)]
    Kin(KinCommand),
    /// Run the whole system on the rig file's devices (real, emulated or simulated) until
    /// Ctrl-C, `q` or `--duration`, then stop every device safely.
    Run(run::RunArgs),
    /// Run the paper's virtual user study on simulated devices and print the score.
    Sim(sim::SimArgs),
    /// Bring up a Parrot AR.Drone 2.0, or emulate one.
    #[command(subcommand)]
    Drone(drone::DroneCommand),
    /// Bring up a KUKA LWR 4+ on FRI, or emulate its KRC.
    #[command(subcommand)]
    Fri(fri::FriCommand),
    /// Find the nodes on a CANopen bus, or emulate CiA 402 drives.
    #[command(subcommand)]
    Canopen(canopen::CanOpenCommand),
    /// EtherCAT: list the SubDevices of a line, or emulate CiA 402 CSV drives on an interface.
    #[command(subcommand)]
    Ecat(ecat::EcatCommand),
    /// Haptic devices: list them, check one live, or emulate one.
    #[command(subcommand)]
    Haptic(haptic::HapticCommand),
    /// Bring up the omni base: jog it by hand.
    #[command(subcommand)]
    Base(base::BaseCommand),
}

/// Joint values, mount and tool, shared by every `tandem kin` subcommand.
#[derive(Debug, clap::Args)]
struct KinArgs {
    /// Joint values, comma-separated: `x,y,theta,q1,...,q7` (m, m, rad, rad...), or `q1,...,q7`
    /// with `--arm-only`.
    #[arg(long, allow_hyphen_values = true, value_name = "LIST")]
    q: String,
    /// Only the arm: 7 joints, results in the arm's base frame (mount ignored).
    #[arg(long)]
    arm_only: bool,
    /// Angles in `--q` (theta and the arm joints) are in degrees.
    #[arg(long)]
    degrees: bool,
    /// Rig configuration to take the mount and tool from (default: the embedded rig).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override the arm mount on the base: `x,y,z,roll,pitch,yaw` (m, rad).
    #[arg(long, allow_hyphen_values = true, value_name = "LIST")]
    mount: Option<String>,
    /// Override the tool on the flange: `x,y,z,roll,pitch,yaw` (m, rad).
    #[arg(long, allow_hyphen_values = true, value_name = "LIST")]
    tool: Option<String>,
    /// Print the JSON on one line.
    #[arg(long)]
    compact: bool,
}

#[derive(Debug, Subcommand)]
enum KinCommand {
    /// Forward kinematics: the TCP position and rotation matrix (row-major).
    Fk(KinArgs),
    /// The geometric Jacobian at the TCP (6xN, linear rows first, row-major), with the FK.
    Jac(KinArgs),
    /// One CLIK joint-velocity solution for a TCP twist, within the joint velocity limits.
    Ik {
        #[command(flatten)]
        args: KinArgs,
        /// The TCP twist `vx,vy,vz,wx,wy,wz` (m/s, rad/s) in the results' frame.
        #[arg(long, allow_hyphen_values = true, value_name = "LIST")]
        twist: String,
        /// Use the damped pseudo-inverse with this damping (instead of removing small
        /// singular values).
        #[arg(
            long,
            value_name = "LAMBDA",
            conflicts_with = "min_singular_value",
            allow_hyphen_values = true
        )]
        damping: Option<f64>,
        /// Remove singular values below this (the paper's pseudo-inverse; default from the
        /// configuration).
        #[arg(long, value_name = "SIGMA", allow_hyphen_values = true)]
        min_singular_value: Option<f64>,
    },
}

fn kin_request(args: &KinArgs) -> anyhow::Result<(kin::KinRequest, RigConfig)> {
    let config = match &args.config {
        Some(path) => RigConfig::load(path)?,
        None => RigConfig::embedded_default()?,
    };
    let chain = if args.arm_only {
        kin::Chain::ArmOnly
    } else {
        kin::Chain::WholeBody
    };
    let what = if args.arm_only {
        "q1..q7"
    } else {
        "x, y, theta, q1..q7"
    };
    let mut q = kin::parse_list("q", &args.q, chain.dof(), what)?;
    if args.degrees {
        let first_angle = if args.arm_only { 0 } else { 2 };
        for v in q.iter_mut().skip(first_angle) {
            *v = v.to_radians();
        }
    }
    let mut body = config.controller.body;
    if let Some(mount) = &args.mount {
        body.mount = kin::parse_transform("mount", mount)?;
    }
    if let Some(tool) = &args.tool {
        body.tool = kin::parse_transform("tool", tool)?;
    }
    Ok((kin::KinRequest { chain, q, body }, config))
}

fn print_json(value: &impl serde::Serialize, compact: bool) -> anyhow::Result<()> {
    let text = if compact {
        serde_json::to_string(value)?
    } else {
        serde_json::to_string_pretty(value)?
    };
    out::outln!("{text}")?;
    Ok(())
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
    /// Print the embedded default rig configuration (simulated devices everywhere).
    PrintDefault,
    /// Parse and validate a rig configuration file.
    Check {
        /// The TOML file.
        file: PathBuf,
        /// Also build what `tandem sim` and `tandem run` build before anything moves: the
        /// simulated devices (reads recordings, checks layouts), the study's rig and the
        /// controller on the configured devices' limits.
        #[arg(long)]
        build: bool,
    },
}

fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Run(args) => run::run(&args).map(|_| ()),
        Command::Kin(KinCommand::Fk(args)) => print_json(&kin_request(&args)?.0.fk(), args.compact),
        Command::Kin(KinCommand::Jac(args)) => {
            print_json(&kin_request(&args)?.0.jacobian(), args.compact)
        }
        Command::Kin(KinCommand::Ik {
            args,
            twist,
            damping,
            min_singular_value,
        }) => {
            let (request, config) = kin_request(&args)?;
            let twist =
                kin::parse_list("twist", &twist, 6, "vx, vy, vz in m/s, wx, wy, wz in rad/s")?;
            let t: [f64; 6] = twist
                .try_into()
                .map_err(|_| anyhow::anyhow!("--twist: expected 6 values"))?;
            let pseudoinverse = match (damping, min_singular_value) {
                (Some(damping), _) => Pseudoinverse::Damped { damping },
                (None, Some(min_singular_value)) => Pseudoinverse::Truncated { min_singular_value },
                (None, None) => config.controller.clik.pseudoinverse,
            };
            pseudoinverse
                .validate()
                .map_err(|e| anyhow::anyhow!("--damping/--min-singular-value: {e}"))?;
            print_json(&request.ik(t, pseudoinverse), args.compact)
        }
        Command::Sim(args) => sim::run(&args),
        Command::Drone(command) => drone::run(command),
        Command::Fri(command) => fri::run(command),
        Command::Canopen(command) => canopen::run(command),
        Command::Ecat(command) => ecat::run(command),
        Command::Haptic(command) => haptic::run(command),
        Command::Base(command) => base::run(command),
        Command::Config(ConfigCommand::PrintDefault) => {
            out::out!("{DEFAULT_RIG}")?;
            Ok(())
        }
        Command::Config(ConfigCommand::Check { file, build }) => {
            let config = RigConfig::load(&file)?;
            if build {
                config
                    .check_buildable()
                    .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
            }
            out::outln!("{}: ok: {}", file.display(), config.summary())?;
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        // The only command whose exit code says more than success or failure.
        Command::Run(args) => run::run(&args),
        command => run(command).map(|()| ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(error) => {
            out::errln!("error: {error}");
            for cause in error.chain().skip(1) {
                out::errln!("  caused by: {cause}");
            }
            if error.downcast_ref::<out::OutputError>().is_some() {
                ExitCode::from(out::EXIT_OUTPUT_ERROR)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
