//! `detangle`: the operator's command line. It parses the arguments
//! ([`cli`]), loads the configuration, and calls the command's function in
//! the `detangle` library; an error is printed with its causes, as
//! `detangle <command>: <message>` on stderr (clap's refusals of bad
//! arguments too), and with `--json` also as a JSON object on stdout.
mod cli;

use std::process::ExitCode;

use anyhow::Result;
use clap::{CommandFactory as _, FromArgMatches as _};
use cli::{BenchCommand, Cli, Command, SessionCommand};
use detangle::bus::BusError;
use detangle::operate::{self, Bus};
use detangle::{bench, calibrate, check, curl, demo, experiment, fit_k, report, status, vision};
use detangle_shared::Config;
use detangle_shared::config::RigArm;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let name = command_name(&args);
    let cli = match Cli::command()
        .try_get_matches_from(&args)
        .and_then(|matches| Cli::from_arg_matches(&matches))
    {
        Ok(cli) => cli,
        Err(e) => refuse_arguments(&name, e),
    };
    match run(cli, &name) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{name}: {}", with_causes(&e));
            ExitCode::FAILURE
        }
    }
}

/// `detangle` and the subcommands named in `args`, as the prefix of every
/// error: `detangle bench stop`. The walk stops at the first flag, where
/// clap stops looking for a subcommand too.
fn command_name(args: &[String]) -> String {
    let mut name = String::from("detangle");
    let mut command = Cli::command();
    for arg in args.iter().skip(1).take_while(|arg| !arg.starts_with('-')) {
        let Some(sub) = command.find_subcommand(arg).cloned() else {
            break;
        };
        name = format!("{name} {}", sub.get_name());
        command = sub;
    }
    name
}

/// Exits as clap would on `error` (2 for bad arguments, 0 for --help and
/// --version), with its message after `name` in place of clap's `error:`.
fn refuse_arguments(name: &str, error: clap::Error) -> ! {
    if !error.use_stderr() {
        error.exit();
    }
    let text = error.render().to_string();
    let text = text.strip_prefix("error: ").unwrap_or(&text);
    eprint!("{name}: {text}");
    std::process::exit(error.exit_code());
}

/// The error and each of its causes once. Some errors of other crates
/// print their cause themselves as well as returning it, and `{e:#}`
/// would show it twice.
fn with_causes(error: &anyhow::Error) -> String {
    let mut text = error.to_string();
    for cause in error.chain().skip(1) {
        let cause = cause.to_string();
        if !text.ends_with(&cause) {
            text += ": ";
            text += &cause;
        }
    }
    text
}

/// Runs the command; `name` (`detangle status`) prefixes the errors the
/// operator's commands print themselves.
fn run(cli: Cli, name: &str) -> Result<ExitCode> {
    match cli.command {
        Command::Demo(args) => {
            let mut config = match args.arm {
                Some(arm) => demo::arm_config(arm.rig_arm())?,
                None => Config::load(args.config.as_deref())?,
            };
            if let Some(wig) = &args.wig {
                config.hang_wig(wig)?;
            }
            let clean = demo::run(config, args.keep, args.live)?;
            return Ok(if clean {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            });
        }
        Command::Experiment(args) => experiment::run(
            &args.name.experiments(),
            &args.out,
            &Config::load(args.config.as_deref())?,
            &args.options(),
            args.live.as_deref(),
            args.json.as_ref().map(|file| file.as_deref()),
        )?,
        Command::Calibrate(args) => calibrate::run(
            &Config::load(Some(&args.config))?,
            &args.config,
            args.mass_g,
            args.samples,
        )?,
        Command::FitK(args) => fit_k::run(
            &args.inputs,
            &args.out,
            &Config::load(args.config.as_deref())?,
        )?,
        Command::Report(args) => report::run(&args.file, &args.out)?,
        Command::WigImage(args) => {
            vision::write_wig_images(&args.out, args.curls, args.width, args.height)?
        }
        Command::VisionEval(args) => vision::run_eval(
            &Config::load(args.config.as_deref())?,
            &args.out,
            args.curls,
        )?,
        Command::Bench(BenchCommand::Stop(args)) => bench::run_stop(
            &Config::load(args.config.as_deref())?,
            args.trips,
            &args.wait_modes(),
            args.firmware_trips(),
            args.live,
            args.out.as_deref(),
        )?,
        Command::Bench(BenchCommand::Sensor(args)) => bench::run_sensor(
            &Config::load(args.config.as_deref())?,
            args.seconds,
            args.out.as_deref(),
        )?,
        Command::Bench(BenchCommand::Estop(args)) => bench::run_estop(
            &Config::load(args.config.as_deref())?,
            args.runs,
            args.out.as_deref(),
        )?,
        Command::Bench(BenchCommand::Freeze(args)) => bench::run_freeze(
            &Config::load(args.config.as_deref())?,
            args.freezes,
            args.out.as_deref(),
        )?,
        Command::Bench(BenchCommand::Franka(args)) => bench::run_franka(
            &demo::arm_config(RigArm::FrankySim)?,
            args.rounds,
            args.trips,
            args.out.as_deref(),
        )?,
        Command::Bench(BenchCommand::Vision(args)) => vision::bench::run(vision::bench::Options {
            runs: args.runs as usize,
            rounds: args.rounds as usize,
            opencv: args.opencv.as_deref(),
            out: args.out.as_deref(),
        })?,
        Command::Bench(BenchCommand::HopReceiver(args)) => {
            bench::stop::hop_receiver(&args.ipc(), args.samples, &args.out)?
        }
        Command::Curl(args) => curl::run(
            &args.images,
            &Config::load(args.config.as_deref())?,
            args.json,
        )?,
        Command::Status(args) => {
            let window = std::time::Duration::from_millis(args.window_ms);
            let status = status::run(args.config.as_deref(), args.json, window);
            return Ok(exit_code(name, args.json, status));
        }
        Command::Session(SessionCommand::Start(args)) => {
            let start = operate::Start {
                hair_length_mm: args.hair_length,
                strategy: args.strategy.map(|s| s.strategy()),
                wig: args.wig.clone(),
                wait: args.wait,
            };
            let result = Bus::open(args.config.as_deref(), "session")
                .and_then(|bus| operate::session_start(&bus, &start, args.json));
            return Ok(exit_code(name, args.json, result));
        }
        Command::Session(SessionCommand::Stop(args)) => {
            let result = Bus::open(args.config.as_deref(), "session")
                .and_then(|bus| operate::session_stop(&bus, args.json));
            return Ok(exit_code(name, args.json, result));
        }
        Command::Stop(args) => {
            let result = Bus::open(args.config.as_deref(), "stop")
                .and_then(|bus| operate::emergency_stop(&bus, args.json));
            return Ok(exit_code(name, args.json, result));
        }
        Command::Clear(args) => {
            let result = Bus::open(args.config.as_deref(), "clear")
                .and_then(|bus| operate::clear(&bus, args.json));
            return Ok(exit_code(name, args.json, result));
        }
        Command::Check(args) => {
            let result = check::run(args.config.as_deref(), args.json);
            return Ok(exit_code(name, args.json, result));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// An operator's command's exit code: its own, or its error's, printed
/// after `name` on stderr and, with `json`, as [`json_error`] on stdout,
/// so that a script reading stdout always gets one object.
fn exit_code(name: &str, json: bool, result: Result<ExitCode, BusError>) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            let code = e.exit_code();
            let message = with_causes(&e.into());
            eprintln!("{name}: {message}");
            if json {
                println!("{}", json_error(name, &message, code));
            }
            ExitCode::from(code)
        }
    }
}

/// The JSON object an operator's command prints with `--json` when it
/// fails before it has anything else to print: `{"command": "detangle
/// status", "error": "no detangle instance runs …", "exit_code": 4}`.
fn json_error(name: &str, message: &str, code: u8) -> serde_json::Value {
    serde_json::json!({ "command": name, "error": message, "exit_code": code })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Error, ErrorKind};

    #[test]
    fn errors_are_prefixed_with_the_command_named() {
        let args = |list: &[&str]| list.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(command_name(&args(&["detangle"])), "detangle");
        assert_eq!(
            command_name(&args(&["detangle", "curl", "a.png"])),
            "detangle curl"
        );
        assert_eq!(
            command_name(&args(&["detangle", "bench", "stop", "--trips", "0"])),
            "detangle bench stop"
        );
        assert_eq!(
            command_name(&args(&["detangle", "session", "start", "--wait"])),
            "detangle session start"
        );
        assert_eq!(
            command_name(&args(&["detangle", "nope", "stop"])),
            "detangle"
        );
        let object = json_error("detangle status", "no instance", 4);
        assert_eq!(
            object,
            serde_json::json!({"command": "detangle status", "error": "no instance", "exit_code": 4})
        );
    }

    #[test]
    fn each_cause_is_printed_once() {
        let gone = || Error::new(ErrorKind::NotFound, "gone");
        let prints_its_cause = anyhow::Error::new(gone()).context("f.csv: gone");
        assert_eq!(with_causes(&prints_its_cause), "f.csv: gone");
        let leaves_it_to_the_chain = anyhow::Error::new(gone())
            .context("reading f.csv")
            .context("fit-k");
        assert_eq!(
            with_causes(&leaves_it_to_the_chain),
            "fit-k: reading f.csv: gone"
        );
    }
}
