//! Locating and loading the ONNX Runtime shared library (`ort` with `load-dynamic`).
//!
//! Order: an explicit path (a `--ort-lib` flag) > the `ORT_DYLIB_PATH` environment variable > the
//! project default [`DEFAULT_RELATIVE_PATH`], looked up relative to the current directory and
//! then to each ancestor of the running executable (so `target/debug/crownsmith` finds the
//! project's copy). The library is loaded once per process; `ort::init()` (which panics on a
//! missing library) is never used.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::ModelError;

/// Where `scripts/setup-ort.sh` installs the library, relative to the project root.
pub const DEFAULT_RELATIVE_PATH: &str = "third_party/ort/onnxruntime/capi/libonnxruntime.so.1.31.1";

/// The environment variable naming the library.
pub const ENV_VAR: &str = "ORT_DYLIB_PATH";

/// Where a library path came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LibrarySource {
    /// An explicit path from the caller (a command-line flag or config file).
    Explicit,
    /// The `ORT_DYLIB_PATH` environment variable.
    Environment,
    /// The project default, found under the current directory or an executable ancestor.
    ProjectDefault,
}

/// A resolved library path.
#[derive(Debug, Clone)]
pub struct LibraryLocation {
    /// The file.
    pub path: PathBuf,
    /// How it was chosen.
    pub source: LibrarySource,
}

/// Resolves the library path without loading it. An explicit path or the environment variable is
/// taken as given when the file exists; otherwise the error lists every place tried.
pub fn locate_library(explicit: Option<&Path>) -> Result<LibraryLocation, ModelError> {
    // A path the user gave explicitly is used or refused, never silently replaced.
    if let Some(p) = explicit {
        if p.is_file() {
            return Ok(LibraryLocation {
                path: p.to_path_buf(),
                source: LibrarySource::Explicit,
            });
        }
        return Err(ModelError::RuntimeNotFound {
            tried: format!("{} (given with --ort-lib: no such file)", p.display()),
        });
    }
    if let Some(v) = std::env::var_os(ENV_VAR).filter(|v| !v.is_empty()) {
        let p = PathBuf::from(v);
        if p.is_file() {
            return Ok(LibraryLocation {
                path: p,
                source: LibrarySource::Environment,
            });
        }
        return Err(ModelError::RuntimeNotFound {
            tried: format!(
                "{} (from {ENV_VAR}: no such file; unset it to use the project default)",
                p.display()
            ),
        });
    }
    let mut tried = Vec::new();
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.push(cwd);
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).map(Path::to_path_buf));
    }
    for root in roots {
        let p = root.join(DEFAULT_RELATIVE_PATH);
        if p.is_file() {
            return Ok(LibraryLocation {
                path: p,
                source: LibrarySource::ProjectDefault,
            });
        }
        tried.push(p.display().to_string());
    }
    Err(ModelError::RuntimeNotFound {
        tried: tried.join(", "),
    })
}

/// The process-wide ONNX Runtime: the loaded library and its environment.
#[derive(Clone)]
pub struct Runtime {
    /// The `ort` environment sessions are built from.
    pub(crate) env: ort::environment::Environment,
    /// The library actually loaded (the first one loaded in this process).
    pub library: PathBuf,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime")
            .field("library", &self.library)
            .finish()
    }
}

static RUNTIME: OnceLock<Runtime> = OnceLock::new();
static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Loads ONNX Runtime once per process (later calls return the first runtime, whatever path
/// they pass: a process can hold only one ONNX Runtime library).
pub fn runtime(explicit: Option<&Path>) -> Result<Runtime, ModelError> {
    if let Some(rt) = RUNTIME.get() {
        return Ok(rt.clone());
    }
    let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(rt) = RUNTIME.get() {
        return Ok(rt.clone());
    }
    let loc = locate_library(explicit)?;
    let path = std::fs::canonicalize(&loc.path).unwrap_or(loc.path.clone());
    let load_err = |reason: String| ModelError::RuntimeLoad {
        path: path.clone(),
        reason,
    };
    let builder = ort::init_from(&path).map_err(|e| load_err(e.to_string()))?;
    let env = builder
        .with_name("crownsmith")
        .build()
        .map_err(|e| load_err(e.to_string()))?;
    tracing::info!(library = %path.display(), source = ?loc.source, "loaded ONNX Runtime");
    let rt = Runtime { env, library: path };
    let _ = RUNTIME.set(rt.clone());
    Ok(rt)
}

/// The ONNX Runtime version string of the loaded library (e.g. `1.31.1`), if loaded.
pub fn loaded_version() -> Option<String> {
    RUNTIME.get()?;
    let info = ort::info();
    info.split(',')
        .find_map(|part| part.trim().strip_prefix("git-branch=rel-"))
        .map(str::to_string)
        .or_else(|| Some(info.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_missing_path_is_an_error_naming_it_not_a_panic() {
        let e = locate_library(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("/nonexistent/libonnxruntime.so") && msg.contains("setup-ort.sh"),
            "{msg}"
        );
    }
}
