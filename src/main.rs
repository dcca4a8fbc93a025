//! `detangle`: the operator's command line. It parses the arguments
//! ([`cli`]), loads the configuration, and calls the command's function in
//! the `detangle` library; an error is printed with its causes.
mod cli;

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser as _;
use cli::{BenchCommand, Cli, Command, SessionCommand};
use detangle::bus::BusError;
use detangle::operate::{self, Bus};
use detangle::{bench, calibrate, check, curl, demo, experiment, fit_k, report, status, vision};
use detangle_shared::Config;

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("detangle: {}", with_causes(&e));
            ExitCode::FAILURE
        }
    }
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

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Demo(args) => {
            let mut config = Config::load(args.config.as_deref())?;
            if let Some(wig) = &args.wig {
                demo::hang_wig(&mut config, wig)?;
            }
            let clean = demo::run(config, args.keep, args.live)?;
            return Ok(if clean {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            });
        }
        Command::Experiment(args) => experiment::run(
            &args.name,
            &args.out,
            &Config::load(args.config.as_deref())?,
            &args.options(),
            args.json.as_deref(),
            args.live.as_deref(),
        )?,
        Command::Calibrate(args) => calibrate::run(
            &Config::load(Some(&args.config))?,
            &args.config,
            args.mass_g,
            args.samples,
        )?,
        Command::FitK(args) => fit_k::run(
            &args.inputs,
            &args.png,
            &Config::load(args.config.as_deref())?,
        )?,
        Command::Report(args) => report::run(&args.file, &args.out)?,
        Command::WigImage(args) => {
            vision::write_wig_images(&args.out, args.curls, args.width, args.height)?
        }
        Command::VisionEval(args) => vision::run_eval(
            &Config::load(args.config.as_deref())?,
            &args.out,
            args.json.as_deref(),
            args.curls,
        )?,
        Command::Bench(BenchCommand::Stop(args)) => bench::run_stop(
            &Config::load(args.config.as_deref())?,
            args.trips,
            &args.wait_modes(),
            args.firmware_trips(),
            args.live,
            args.json.as_deref(),
        )?,
        Command::Bench(BenchCommand::Sensor(args)) => bench::run_sensor(
            &Config::load(args.config.as_deref())?,
            args.seconds,
            args.json.as_deref(),
        )?,
        Command::Bench(BenchCommand::Estop(args)) => bench::run_estop(
            &Config::load(args.config.as_deref())?,
            args.runs,
            args.json.as_deref(),
        )?,
        Command::Bench(BenchCommand::Freeze(args)) => bench::run_freeze(
            &Config::load(args.config.as_deref())?,
            args.freezes,
            args.json.as_deref(),
        )?,
        Command::Bench(BenchCommand::Vision(args)) => {
            vision::run_bench(args.runs as usize, args.json.as_deref())?
        }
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
            return Ok(exit_code("status", status));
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
            return Ok(exit_code("session start", result));
        }
        Command::Session(SessionCommand::Stop(args)) => {
            let result = Bus::open(args.config.as_deref(), "session")
                .and_then(|bus| operate::session_stop(&bus, args.json));
            return Ok(exit_code("session stop", result));
        }
        Command::Stop(args) => {
            let result = Bus::open(args.config.as_deref(), "stop")
                .and_then(|bus| operate::emergency_stop(&bus, args.json));
            return Ok(exit_code("stop", result));
        }
        Command::Clear(args) => {
            let result = Bus::open(args.config.as_deref(), "clear")
                .and_then(|bus| operate::clear(&bus, args.json));
            return Ok(exit_code("clear", result));
        }
        Command::Check(args) => {
            let result = check::run(args.config.as_deref(), args.json);
            return Ok(exit_code("check", result));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// An operator's command's exit code: its own, or its error's, printed.
fn exit_code(command: &str, result: Result<ExitCode, BusError>) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            let code = e.exit_code();
            eprintln!("detangle {command}: {}", with_causes(&e.into()));
            ExitCode::from(code)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Error, ErrorKind};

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
