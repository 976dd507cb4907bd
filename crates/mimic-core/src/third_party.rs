//! Where the native pieces fetched by `scripts/bootstrap.sh` live.
//!
//! The folder is `third_party/` of the checkout the binary was built from (recorded at build time
//! through `.cargo/config.toml`), unless `MIMIC_THIRD_PARTY` names another one at run time.

use std::path::PathBuf;

/// Environment variable that overrides the third-party folder at run time.
pub const OVERRIDE_VAR: &str = "MIMIC_THIRD_PARTY";

/// The third-party folder.
pub fn root() -> PathBuf {
    if let Some(dir) = std::env::var_os(OVERRIDE_VAR).filter(|d| !d.is_empty()) {
        return PathBuf::from(dir);
    }
    match option_env!("MIMIC_THIRD_PARTY_DIR") {
        Some(dir) => PathBuf::from(dir),
        None => PathBuf::from("third_party"),
    }
}

/// The gym-aloha scenes (`bimanual_viperx_*.xml`, meshes).
pub fn aloha_assets() -> PathBuf {
    root().join("aloha")
}

/// The LASA handwriting dataset's `.mat` files.
pub fn lasa_dir() -> PathBuf {
    root().join("lasa")
}

/// MuJoCo's shared library folder.
pub fn mujoco_lib_dir() -> PathBuf {
    root().join("mujoco").join("lib")
}

/// What to run when something here is missing.
pub const FIX_HINT: &str = "run scripts/bootstrap.sh";
