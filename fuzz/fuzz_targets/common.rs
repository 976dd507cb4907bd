//! Shared by the fuzz targets: a scratch folder of this process, the repository's fixtures, and
//! the allocation limit.

#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};

/// The largest single allocation a target may make: what libFuzzer's `-malloc_limit_mb=2048`
/// would enforce. libFuzzer checks its limit through a sanitizer's malloc hooks, and these
/// targets build without a sanitizer (`-s none`), so the limit is kept here: a larger request
/// (an allocation sized by a number read from the input) aborts with a message, which libFuzzer
/// records as a crash with the input that made it.
pub const MALLOC_LIMIT_BYTES: usize = 2048 << 20;

struct LimitedAlloc;

// SAFETY: every call is passed on unchanged to the system allocator; the only addition is an
// abort before a request over the limit, which allocates nothing.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for LimitedAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        check(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn check(size: usize) {
    if size > MALLOC_LIMIT_BYTES {
        // No allocation here: the message is a fixed string written straight to stderr.
        use std::io::Write;
        let _ = std::io::stderr().write_all(b"==mimic-fuzz== allocation over the 2048 MB limit (sized by the input)\n");
        std::process::abort();
    }
}

#[global_allocator]
static ALLOC: LimitedAlloc = LimitedAlloc;

/// The repository's test fixtures.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures")
}

/// A scratch folder of this process (in memory where /dev/shm exists), created once.
pub fn scratch(name: &str) -> PathBuf {
    let base = if Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
    let dir = base.join(format!("mimic-fuzz-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// The one file of this process the target writes its input into (named `name`, in a scratch
/// folder made on first use), for readers that take a path.
pub fn input_file(name: &str) -> &'static Path {
    static P: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    P.get_or_init(|| scratch("input").join(name))
}

/// Copies `src` into `dst` recursively, leaving out folders named in `skip`.
pub fn copy_dir(src: &Path, dst: &Path, skip: &[&str]) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for e in std::fs::read_dir(src).expect("read_dir") {
        let e = e.expect("entry");
        let name = e.file_name();
        if skip.iter().any(|s| name == *s) {
            continue;
        }
        let to = dst.join(&name);
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &to, skip);
        } else {
            std::fs::write(&to, std::fs::read(e.path()).expect("read")).expect("write");
        }
    }
}
