//! Build script shared by the crates whose binaries and tests load libmujoco: it records an rpath
//! to the MuJoCo that `scripts/bootstrap.sh` unpacked, so they run without `LD_LIBRARY_PATH`.
//! `MUJOCO_DYNAMIC_LINK_DIR` comes from `.cargo/config.toml` (or the environment).

// `pub` so that `mimic-cli/build.rs` can call it as a module.
#[allow(dead_code)]
pub fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    match std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) if !dir.is_empty() => {
            println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
        }
        _ => println!(
            "cargo::warning=MUJOCO_DYNAMIC_LINK_DIR is unset: run scripts/bootstrap.sh, \
             and build from the checkout so .cargo/config.toml applies"
        ),
    }
}
