//! The command line: definitions only; `lib.rs` dispatches.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "offcomm", version, about = "Offline communication learning for cooperative multi-agent RL")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// A config file with the run's output folder and overrides.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Experiment config (TOML), e.g. config/quickstart.toml.
    pub config: PathBuf,
    /// Output folder of the run [default: runs/<config name>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override a config key: --set collect.episodes=100 (TOML values; bare words are strings).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the whole pipeline of a config: collect its dataset (what is missing of it), then
    /// train on it with evaluation, and print the scores.
    Run(RunArgs),
    /// Collect the config's dataset: dataset server and actors only.
    Collect(RunArgs),
    /// Train on the config's stored dataset: dataset server, learner and evaluation actors;
    /// resumes from the run's checkpoint if there is one.
    Train(RunArgs),
    /// Evaluate a policy file in the environment on the held-out evaluation seeds.
    Eval {
        #[command(flatten)]
        run: RunArgs,
        /// Policy file [default: <out>/learner/policy.bin].
        #[arg(long)]
        policy: Option<PathBuf>,
    },
    /// Run the dataset server of a config by hand (the launcher starts it for you).
    Server(RunArgs),
    /// Run one actor of a config by hand (the launcher starts them for you).
    Actor {
        #[command(flatten)]
        run: RunArgs,
        /// Index of this actor, below actors.count.
        #[arg(long)]
        id: u32,
    },
    /// Run the learner of a config by hand (the launcher starts it for you).
    Learner(RunArgs),
    /// Run one evaluation actor of a config by hand (the launcher starts them for you).
    Evaluator {
        #[command(flatten)]
        run: RunArgs,
        /// Index of this evaluation actor, below eval.actors.
        #[arg(long)]
        id: u32,
    },
    /// Inspect and check stored datasets.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// Tables of normalised scores (mean +- std over seeds, the paper's beside them), the head
    /// table and learning-curve figures of the training runs under the given folders; written
    /// into each of them as report.md.
    Report {
        /// Run or sweep folders.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Score each finished run's final policy on this many held-out episodes (the first N
        /// of its evaluation seeds, the expert on the same) instead of taking its last
        /// evaluation; each score is kept in the run's learner/final-N.json, so it is computed
        /// once per policy. Training folders only.
        #[arg(long, value_name = "N")]
        episodes: Option<u64>,
    },
    /// Many training runs from one sweep file (datasets x methods x seeds), scheduled over the
    /// cores and resumable, e.g. config/sweeps/table1-room.toml; or a grid file of the
    /// imaginary game (n x p x runs, `[grid]`), e.g. config/sweeps/figure1-game.toml.
    Sweep {
        /// The sweep file (TOML).
        file: PathBuf,
        /// Output folder [default: runs/<sweep file name>].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a config key in every collection and training run of the sweep (not in
        /// its `prepare` runs: see --prepare-set); for a grid, a key of its `[grid]` table:
        /// --set grid.runs=5.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Override a config key in the sweep's `prepare` runs (the medium policies its
        /// datasets collect with). A policy prepared before with other settings is an error,
        /// never silently reused.
        #[arg(long = "prepare-set", value_name = "KEY=VALUE")]
        prepare_sets: Vec<String>,
        /// These seeds instead of the sweep file's, e.g. --seeds 1 for a quick look, or --seeds
        /// 4,5 to add two seeds to a finished sweep (into the same folder; nothing is redone).
        #[arg(long, value_delimiter = ',')]
        seeds: Option<Vec<u64>>,
        /// Only these datasets of the sweep's, by name, e.g. --datasets MMM-medium-random; a
        /// `prepare` entry then runs only if one of them collects with its policy.
        #[arg(long, value_delimiter = ',')]
        datasets: Option<Vec<String>>,
        /// Only these methods of the sweep's, by name, e.g. --methods MHCI,scratch.
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
        /// Train finished runs on to a longer budget: a run that finished as this sweep would
        /// train it but for fewer `learner.steps` (e.g. --set learner.steps=6000 after 3000)
        /// resumes from its checkpoint. Without it such a run stops the sweep; a finished run
        /// that differs in any other setting always does.
        #[arg(long)]
        extend: bool,
        /// Another sweep's output folder whose finished runs are copied instead of trained
        /// again, where a run's resolved config (but for its folders) and dataset episodes
        /// are this sweep's; adds to the sweep file's `reuse`. Repeatable.
        #[arg(long, value_name = "DIR")]
        reuse: Vec<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// Episode count, and per source the count and mean return.
    Info {
        /// Dataset folder (a run's `dataset/`).
        dir: PathBuf,
    },
    /// Check every record's checksum and decode every episode; exits non-zero on damage.
    Verify {
        /// Dataset folder.
        dir: PathBuf,
    },
    /// Export to numpy .npz: PyMARL-like padded arrays (E, T, N, ...) with `filled`, `source`
    /// and `messages` (layout: README, "Datasets").
    Export {
        /// Dataset folder (a store or a mixture).
        dir: PathBuf,
        /// The .npz file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Build a named mixture of source datasets, e.g. Room-expert-expert-medium: by default a
    /// mixture manifest that reads the folders in place (nothing copied).
    Mix {
        /// Source dataset folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Folder of the mixture (new).
        #[arg(long)]
        out: PathBuf,
        /// Name of the mixture [default: the name of --out].
        #[arg(long)]
        name: Option<String>,
        /// Copy the episodes into a new store instead.
        #[arg(long)]
        copy: bool,
        /// Take the first N episodes of every source folder [default: all].
        #[arg(long, value_name = "N")]
        take: Option<u64>,
    },
    /// Zero the messages of chosen senders in a share of the episodes (paper, appendix G) and
    /// write the result as a new dataset: `--senders 0-3 --share 0.5 --senders 4-7` masks
    /// senders 0-3 in half of each source's episodes and senders 4-7 in the other half.
    Mask {
        /// Dataset folder.
        dir: PathBuf,
        /// Folder of the masked copy (new).
        #[arg(long)]
        out: PathBuf,
        /// Senders of one group, e.g. 0-3 or 0,2,5; repeat for more groups.
        #[arg(long, required = true, value_name = "LIST")]
        senders: Vec<String>,
        /// Share of each source's episodes for the group of the same position; the last group
        /// may go without, and then takes every episode left.
        #[arg(long, value_name = "FRACTION")]
        share: Vec<f64>,
        /// Seed of the choice of episodes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}
