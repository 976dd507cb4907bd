//! `mimic report RUN [RUN...]`: flags to [`mimic::ReportSpec`]; prints the page's path.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use mimic_core::text::count;

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Run folders: one gets its own page (RUN/report.html); several are laid over each other
    /// on one page (report.html in their common parent folder).
    #[arg(required = true, value_name = "RUN")]
    runs: Vec<PathBuf>,
    /// Where to write the page instead.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    let r = mimic::report(&mimic::ReportSpec { runs: args.runs.clone(), out: args.out.clone() })?;
    println!("wrote {} ({}, {})", r.path.display(), count(r.runs, "run"), count(r.plots, "plot"));
    for b in &r.beside {
        println!("  beside it: {}", b.display());
    }
    Ok(ExitCode::SUCCESS)
}
