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
/// ibc` and `scripts/bench/act.sh` (`docs/performance.md`).
///
/// Where the kernel offers transparent huge pages, the same settings and malloc's huge pages
/// (`glibc.malloc.hugetlb=1`, which only a tunable read at start-up turns on) are given by
/// running this program again, at once, with them in `GLIBC_TUNABLES`: the large blocks of a
/// camera ACT at 480x640 are then mapped 2 MiB at a time, not faulted in and cleared 4 KiB at a
/// time every step. A `GLIBC_TUNABLES` that names a malloc setting is the user's choice and is
/// left alone: `glibc.malloc.hugetlb=0` turns huge pages off, and the thresholds with them unless
/// it names those too.
#[allow(unsafe_code)]
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // Read as bytes: glibc takes a value that is not UTF-8 too.
        let tunables = std::env::var_os("GLIBC_TUNABLES");
        if tunables.as_ref().is_some_and(|t| t.to_string_lossy().contains("glibc.malloc.")) {
            return;
        }
        if huge_pages_offered() {
            reexec_with_huge_pages(tunables);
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

/// Whether the kernel gives transparent huge pages to memory that asks for them.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn huge_pages_offered() -> bool {
    std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled").is_ok_and(|s| s.contains("[always]") || s.contains("[madvise]"))
}

/// Replaces this process with the same program (`/proc/self/exe`: the image that runs, even if
/// its file was rebuilt since), the same arguments and environment, plus malloc's settings in
/// `GLIBC_TUNABLES`, which the new image reads and so does not come here again. Returns only if
/// that cannot be done; the caller then tunes malloc in place.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn reexec_with_huge_pages(tunables: Option<std::ffi::OsString>) {
    use std::os::unix::process::CommandExt;
    let ours = "glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=67108864";
    let value = match tunables {
        Some(mut theirs) if !theirs.is_empty() => {
            theirs.push(":");
            theirs.push(ours);
            theirs
        }
        _ => ours.into(),
    };
    let mut args = std::env::args_os();
    let Some(arg0) = args.next() else { return };
    let _cannot = std::process::Command::new("/proc/self/exe").arg0(arg0).args(args).env("GLIBC_TUNABLES", value).exec();
}
