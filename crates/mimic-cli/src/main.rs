//! `mimic`: train imitation-learning policies from demonstrations on the CPU and evaluate them.

fn main() -> std::process::ExitCode {
    mimic_cli::main()
}
