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
    tune_allocator();
    mimic_cli::main()
}

/// glibc's malloc, told to keep the memory a training step frees for the next step. By default
/// it gives the top of its heap back to the system once twice its mmap threshold is free there,
/// a threshold that starts at 128 KiB and grows only to the largest mapped block freed so far: a
/// training step of a small policy (BC's MLP, whose blocks are 256 KiB) then frees its few MiB
/// at the top, has them trimmed and pays a page fault and a cleared page for every 4 KiB of them
/// again the next step (392,000 faults in 1000 steps). Now blocks below 32 MiB (glibc's largest
/// threshold, where the default ends up for the camera policies) come from the heap and its top
/// is trimmed once 64 MiB of it are free: 3,400 faults, and the camera ACT's peak memory where it
/// was (a larger trim threshold kept 100 MB more). Measured with `mimic bench bc`, `mimic bench
/// ibc` and `scripts/bench/act.sh` (`docs/performance.md`). A `GLIBC_TUNABLES` that names a
/// malloc setting is the user's choice and is left alone.
#[allow(unsafe_code)]
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // Read as bytes: glibc takes a value that is not UTF-8 too.
        if std::env::var_os("GLIBC_TUNABLES").is_some_and(|t| t.to_string_lossy().contains("glibc.malloc.")) {
            return;
        }
        // glibc's malloc.h.
        const M_TRIM_THRESHOLD: std::ffi::c_int = -1;
        const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
        unsafe extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        // SAFETY: mallopt takes two integers and changes only malloc's parameters; called
        // before any thread exists. A refused value (it returns 0) leaves glibc's default.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, 64 << 20);
        }
    }
}
