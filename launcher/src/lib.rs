//! The `offcomm` command: the CLI, the launcher that starts, watches and stops every process of
//! a run from one config, and the entry points of each process role.

pub mod cli;
pub mod grid;
mod launch;
pub mod report;
mod scores;
pub mod signals;
pub mod supervise;
pub mod sweep;

use std::path::Path;

use anyhow::{bail, Context, Result};
use clap::Parser;

use cli::{Cli, Command, DatasetCommand, RunArgs};
use offcomm_settings::Config;

/// Parses the command line, runs it, and maps an error to a one-line message and exit code 1.
pub fn main() -> i32 {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("offcomm: error: {e:#}");
            1
        }
    }
}

fn load(args: &RunArgs) -> Result<Config> {
    Ok(Config::load(&args.config, &args.sets, args.out.as_deref())?)
}

/// Runs one command; returns the process exit code.
pub fn run(cli: Cli) -> Result<i32> {
    match cli.command {
        Command::Collect(args) => launch::collect(&load(&args)?),
        Command::Run(args) => {
            let cfg = load(&args)?;
            match launch::collect(&cfg)? {
                0 => launch::train(&cfg),
                code => Ok(code),
            }
        }
        Command::Train(args) => launch::train(&load(&args)?),
        Command::Eval { run, policy } => launch::eval(&load(&run)?, policy.as_deref()),
        Command::Learner(args) => {
            let cfg = load(&args)?;
            let stop = signals::install();
            let s = offcomm_learner::run::run_learner(&cfg, stop)?;
            eprintln!("learner: {} steps done, outputs in {}", s.steps, s.dir.display());
            Ok(0)
        }
        Command::Evaluator { run, id } => {
            let cfg = load(&run)?;
            let stop = signals::install();
            offcomm_actors::learned::run_evaluator(&cfg, id, stop)
                .with_context(|| format!("evaluation actor {id}"))?;
            Ok(0)
        }
        Command::Server(args) => {
            let cfg = load(&args)?;
            let stop = signals::install();
            let s = offcomm_dataset::server::run_server(&cfg, stop)?;
            eprintln!("offcomm: dataset server: {s}");
            Ok(0)
        }
        Command::Actor { run, id } => {
            let cfg = load(&run)?;
            let stop = signals::install();
            offcomm_actors::run_actor(&cfg, id, stop).with_context(|| format!("actor {id}"))?;
            Ok(0)
        }
        Command::Dataset(DatasetCommand::Info { dir }) => {
            print!("{}", offcomm_dataset::tools::info(&dir).with_context(|| at(&dir))?);
            Ok(0)
        }
        Command::Dataset(DatasetCommand::Verify { dir }) => {
            let report = offcomm_dataset::tools::verify(&dir).with_context(|| at(&dir))?;
            print!("{report}");
            Ok(if report.is_ok() { 0 } else { 2 })
        }
        Command::Dataset(DatasetCommand::Export { dir, out }) => {
            let report = offcomm_dataset::tools::export(&dir, &out)
                .with_context(|| format!("exporting {} to {}", dir.display(), out.display()))?;
            print!("{report}");
            Ok(0)
        }
        Command::Dataset(DatasetCommand::Mix { dirs, out, name, copy, take }) => {
            let name = name
                .or_else(|| out.file_name().map(|n| n.to_string_lossy().into_owned()))
                .unwrap_or_default();
            let opts = offcomm_dataset::tools::MixOptions { name, copy, take };
            let info = offcomm_dataset::tools::mix(&dirs, &out, &opts)
                .with_context(|| format!("mixing into {}", out.display()))?;
            print!("{info}");
            Ok(0)
        }
        Command::Dataset(DatasetCommand::Mask { dir, out, senders, share, seed }) => {
            let groups = mask_groups(&senders, &share)?;
            let report = offcomm_dataset::tools::mask(&dir, &out, &groups, seed)
                .with_context(|| format!("masking {} into {}", dir.display(), out.display()))?;
            print!("{report}");
            Ok(0)
        }
        Command::Report { runs, episodes } => {
            print!("{}", report::report(&runs, episodes)?);
            Ok(0)
        }
        Command::Sweep { file, out, sets, prepare_sets, seeds, datasets, methods, reuse, extend } => {
            if grid::is_grid(&file) {
                if seeds.is_some()
                    || datasets.is_some()
                    || methods.is_some()
                    || !prepare_sets.is_empty()
                    || !reuse.is_empty()
                    || extend
                {
                    bail!(
                        "{}: a grid has cells and runs, not seeds, datasets, methods, prepare runs, runs to \
                         reuse or extend: use --set grid.runs=N or --set 'grid.agents=[...]'",
                        file.display()
                    );
                }
                grid::run(&file, out.as_deref(), &sets)
            } else {
                let options = sweep::Options {
                    extra: &sets,
                    prepare_extra: &prepare_sets,
                    seeds: seeds.as_deref(),
                    datasets: datasets.as_deref(),
                    methods: methods.as_deref(),
                    reuse: &reuse,
                    extend,
                };
                sweep::run(&file, out.as_deref(), &options)
            }
        }
    }
}

/// Pairs each `--senders` with the `--share` of the same position; the last may go without.
fn mask_groups(senders: &[String], shares: &[f64]) -> Result<Vec<offcomm_dataset::tools::MaskGroup>> {
    if shares.len() != senders.len() && shares.len() + 1 != senders.len() {
        bail!(
            "{} --senders and {} --share: give a share for every group, or for all but the last",
            senders.len(),
            shares.len()
        );
    }
    senders
        .iter()
        .enumerate()
        .map(|(i, list)| {
            let senders = offcomm_dataset::tools::parse_senders(list)?;
            Ok(offcomm_dataset::tools::MaskGroup { senders, share: shares.get(i).copied() })
        })
        .collect()
}

/// The machine's cores (what `actors.count = "auto"` resolves to).
pub fn cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

fn at(dir: &Path) -> String {
    format!("reading the dataset in {}", dir.display())
}
