//! The `mimic` command line: clap's flags turned into the specs of the application library
//! ([`mimic`]), its reports into text or JSON. [`Cli`] is public so that a test can parse every
//! command line the docs show.

pub mod act_cmds;
pub mod bench_cmd;
pub mod config_cmd;
pub mod console;
pub mod dataset_cmd;
pub mod doctor;
pub mod offline_cmd;
pub mod primitives_cmd;
pub mod report_cmd;
pub mod serve_cmd;
pub mod sim_cmd;
pub mod train_cmd;

pub use mimic::{devices, error_chain, mpi_job};

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "mimic", version = env!("MIMIC_VERSION"), about = "Imitation learning on the CPU: BC, IBC, ACT, DMP/ProMP on LeRobot ALOHA data")]
pub struct Cli {
    /// More log output on stderr (-v info, -vv debug, -vvv trace).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Worker threads for tensor work, decoding and parallel episodes (default: one per core; in
    /// an MPI job, the host's cores shared by its ranks there; also RAYON_NUM_THREADS). Small MLP
    /// policies train faster on 1: their matrix products are too small to split across cores,
    /// and waking the second thread costs more than it gains.
    #[arg(long, global = true, value_name = "N")]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check the native dependencies: MuJoCo, the ALOHA scenes, headless rendering, FFmpeg, LASA.
    Doctor(doctor::DoctorArgs),
    /// Work with experiment configs.
    #[command(subcommand)]
    Config(config_cmd::ConfigCommand),
    /// Inspect LeRobot datasets (v2.0, v2.1, v3.0).
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
    /// Train a policy from a config into a run folder (bc, ibc, act, promp, dmp); --resume RUN continues one.
    Train(train_cmd::TrainArgs),
    /// Record scripted demonstrations in simulation into a LeRobot v3.0 dataset.
    Record(sim_cmd::RecordArgs),
    /// DAgger: train on the demonstrations, then roll the policy out, label its states with the re-planning expert, add them and retrain, round by round.
    Dagger(train_cmd::DaggerArgs),
    /// Evaluate policies.
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Write a run's HTML report page (config, curves, evaluations, video), or one page over several runs.
    Report(report_cmd::ReportArgs),
    /// Serve a policy over stdin/stdout (JSON lines) for Python evaluators such as gym-aloha.
    Serve(serve_cmd::ServeArgs),
    /// Movement primitives (DMP) on the LASA handwriting dataset.
    #[command(subcommand)]
    Primitives(primitives_cmd::PrimitivesCommand),
    /// Measure throughput (prints numbers).
    #[command(subcommand)]
    Bench(bench_cmd::BenchCommand),
    /// Import a policy trained elsewhere into a mimic checkpoint.
    #[command(subcommand)]
    Import(act_cmds::ImportCommand),
    /// Export a mimic checkpoint in another tool's format.
    #[command(subcommand)]
    Export(act_cmds::ExportCommand),
    /// Run a checkpoint's model on a SafeTensors batch of (normalized) inputs.
    Predict(act_cmds::PredictArgs),
    /// A worker process of a parent `record` or `eval sim --workers N` (its job on stdin).
    #[command(hide = true)]
    Worker {
        /// `record` or `eval-sim`.
        kind: String,
    },
}

#[derive(Debug, Subcommand)]
enum EvalCommand {
    /// Closed-loop evaluation in simulation (ALOHA or particle): success rate, reward stages.
    Sim(sim_cmd::EvalSimArgs),
    /// A trained policy against its run's held-out demonstrations: MSE, L1, error by horizon.
    Offline(offline_cmd::EvalOfflineArgs),
}

fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("MIMIC_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    // A second call (a second embedded command) keeps the first subscriber.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

fn dispatch(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Doctor(args) => doctor::run(&args),
        Command::Config(cmd) => config_cmd::run(&cmd),
        Command::Dataset(cmd) => dataset_cmd::run(&cmd),
        Command::Bench(cmd) => bench_cmd::run(&cmd),
        Command::Import(cmd) => act_cmds::import(&cmd),
        Command::Export(cmd) => act_cmds::export(&cmd),
        Command::Predict(args) => act_cmds::predict(&args),
        Command::Record(args) => sim_cmd::record(&args),
        Command::Train(args) => train_cmd::run(&args),
        Command::Dagger(args) => train_cmd::dagger(&args),
        Command::Serve(args) => serve_cmd::run(&args),
        Command::Report(args) => report_cmd::run(&args),
        Command::Primitives(cmd) => primitives_cmd::run(&cmd),
        Command::Eval(EvalCommand::Sim(args)) => sim_cmd::eval_sim(&args),
        Command::Eval(EvalCommand::Offline(args)) => offline_cmd::run(&args),
        Command::Worker { kind } => mimic::worker_main(&kind).map(|()| ExitCode::SUCCESS),
    }
}

/// The `mimic` program.
pub fn main() -> ExitCode {
    // Output piped into `head` and closed early: stop quietly as a SIGPIPE'd program does (exit
    // 141), instead of a panic report about the failed print.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info.payload().downcast_ref::<String>().map(String::as_str).unwrap_or_default();
        if msg.contains("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default_hook(info);
    }));
    let cli = Cli::parse();
    init_logging(cli.verbose);
    // Under mpirun/srun: join the job first (every rank must, before anything can fail alone).
    let _job = match mpi_job::init() {
        Ok(job) => job,
        Err(e) => {
            eprintln!("error: cannot join the MPI job: {}", error_chain(&e));
            return ExitCode::FAILURE;
        }
    };
    if let Err(e) = mimic_kernels::from_env() {
        eprintln!("{}error: {e}", mpi_job::rank_prefix());
        return mpi_job::fail(2);
    }
    if cli.threads == Some(0) {
        eprintln!("{}Error: --threads must be at least 1", mpi_job::rank_prefix());
        return mpi_job::fail(2);
    }
    if let Some(n) = cli.threads.or_else(|| if std::env::var_os("RAYON_NUM_THREADS").is_some() { None } else { mpi_job::default_threads() }) {
        if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(n).build_global() {
            eprintln!("{}Error: cannot set up {n} worker threads: {e}", mpi_job::rank_prefix());
            return mpi_job::fail(1);
        }
    }
    // Training, closed-loop evaluation and recording share their work across the ranks of an
    // MPI job; any other command runs on rank 0 alone (the others would only repeat it).
    let shared = matches!(cli.command, Command::Train(_) | Command::Dagger(_) | Command::Record(_) | Command::Eval(EvalCommand::Sim(_)) | Command::Worker { .. });
    if !shared && !mimic_core::dist::is_root() {
        return ExitCode::SUCCESS;
    }
    let result = dispatch(cli.command);
    match result {
        Ok(code) => code,
        Err(e) => {
            // One write, so that the lines of a job's ranks, forwarded by mpirun, do not interleave.
            let line = format!("{}error: {}\n", mpi_job::rank_prefix(), error_chain(&e));
            let _ = std::io::Write::write_all(&mut std::io::stderr().lock(), line.as_bytes());
            mpi_job::fail(1)
        }
    }
}
