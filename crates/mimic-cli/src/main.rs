//! `mimic`: train imitation-learning policies from demonstrations on the CPU and evaluate them.

#[allow(unsafe_code)]
fn main() -> std::process::ExitCode {
    // burn makes some tensors on its default device without being told one: the optimizer state
    // read back when a run resumes (moved to each parameter's device at the next step). In a
    // build with the CUDA backend that default is CUDA, which panics on a machine without the
    // driver; mimic always names its devices, so the default is the CPU backend. Set here,
    // before any thread exists; a `BURN_DEVICE` the user set is kept.
    if std::env::var_os("BURN_DEVICE").is_none() {
        // SAFETY: the first statement of the program: no other thread runs yet.
        unsafe { std::env::set_var("BURN_DEVICE", "flex") };
    }
    mimic_cli::main()
}
