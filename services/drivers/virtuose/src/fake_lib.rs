//! Finding the fake VirtuoseAPI library of this repository (crate `virtuose-fake`), for tests
//! and benchmarks that exercise the real loading path.

use std::{
    path::{Path, PathBuf},
    process::Command,
    sync::OnceLock,
};

/// File name of the fake library on this platform (`libvirtuose_fake.so` on Linux).
#[must_use]
pub fn file_name() -> String {
    format!("{}virtuose_fake{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX)
}

/// The fake library next to the running executable (`target/<profile>/`, or its parent for
/// test executables in `deps/`), if it was built there.
#[must_use]
pub fn near_executable() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?;
    [Some(dir), dir.parent()].into_iter().flatten().map(|d| d.join(file_name())).find(|p| p.exists())
}

/// Builds the fake library (once per process) and returns its path.
///
/// It is built by a nested `cargo build` into its own target directory under the running
/// executable's target directory, so it never waits on the lock of the build that is running
/// the tests, and is always up to date with its sources. `VIRTUOSE_FAKE_LIB` overrides.
pub fn build() -> Result<PathBuf, String> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BUILT.get_or_init(build_uncached).clone()
}

fn build_uncached() -> Result<PathBuf, String> {
    if let Some(path) = std::env::var_os("VIRTUOSE_FAKE_LIB") {
        let path = PathBuf::from(path);
        return if path.exists() {
            Ok(path)
        } else {
            Err(format!("VIRTUOSE_FAKE_LIB={} does not exist", path.display()))
        };
    }
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../virtuose-fake/Cargo.toml");
    let exe = std::env::current_exe().map_err(|e| format!("current executable: {e}"))?;
    // <target>/<profile>/deps/<test> or <target>/<profile>/<bin>: the target dir is above the profile.
    let target = exe
        .ancestors()
        .find(|a| a.file_name().is_some_and(|n| n == "deps"))
        .and_then(Path::parent)
        .or_else(|| exe.parent())
        .and_then(Path::parent)
        .ok_or_else(|| format!("no target directory above {}", exe.display()))?
        .join("virtuose-fake");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let output = Command::new(&cargo)
        .arg("build")
        .arg("--quiet")
        .arg("--manifest-path")
        .arg(&manifest)
        .arg("-p")
        .arg("virtuose-fake")
        .arg("--target-dir")
        .arg(&target)
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .map_err(|e| format!("running {} build for the fake library: {e}", cargo.to_string_lossy()))?;
    if !output.status.success() {
        return Err(format!(
            "building the fake library ({}) failed:\n{}",
            manifest.display(),
            String::from_utf8_lossy(&output.stderr)
        ));
    }
    let path = target.join("debug").join(file_name());
    if path.exists() { Ok(path) } else { Err(format!("the fake library was built but {} is missing", path.display())) }
}

/// The fake library's own fault-injection and inspection calls (`virtFakeCommand`,
/// `virtFakeQuery`), which the vendor's library does not have. For tests and benchmarks.
pub struct FakeControl {
    command: unsafe extern "C" fn(*mut std::ffi::c_void, *const std::ffi::c_char) -> std::ffi::c_int,
    query: unsafe extern "C" fn(
        *mut std::ffi::c_void,
        *const std::ffi::c_char,
        *mut f32,
        std::ffi::c_int,
    ) -> std::ffi::c_int,
    _lib: libloading::Library,
}

impl std::fmt::Debug for FakeControl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FakeControl")
    }
}

#[allow(unsafe_code)]
impl FakeControl {
    /// Opens the fake library at `path` (the same one the driver loaded: the dynamic loader
    /// returns the already loaded image, so contexts are shared).
    pub fn load(path: &Path) -> Result<Self, String> {
        // SAFETY: the fake library of this repository; its initialisers are Rust statics.
        let lib = unsafe { libloading::Library::new(path) }.map_err(|e| format!("{}: {e}", path.display()))?;
        // SAFETY: the fake's exported signatures (see virtuose-fake's exports).
        let command = *unsafe { lib.get(b"virtFakeCommand") }.map_err(|e| format!("virtFakeCommand: {e}"))?;
        // SAFETY: as above.
        let query = *unsafe { lib.get(b"virtFakeQuery") }.map_err(|e| format!("virtFakeQuery: {e}"))?;
        Ok(Self { command, query, _lib: lib })
    }

    /// Sends a text command to the device `raw` (a [`crate::api::Context::raw`]).
    pub fn command(&self, raw: usize, text: &str) -> Result<(), String> {
        let c = std::ffi::CString::new(text).map_err(|e| e.to_string())?;
        // SAFETY: the fake checks the context against its open set before using it.
        let rc = unsafe { (self.command)(raw as *mut std::ffi::c_void, c.as_ptr()) };
        if rc == 0 { Ok(()) } else { Err(format!("fake command {text:?} failed")) }
    }

    /// Reads a named quantity of the device `raw`.
    pub fn query(&self, raw: usize, what: &str) -> Result<Vec<f64>, String> {
        let c = std::ffi::CString::new(what).map_err(|e| e.to_string())?;
        let mut buf = [0.0f32; 16];
        // SAFETY: the fake checks the context and writes at most `n` floats.
        let n = unsafe { (self.query)(raw as *mut std::ffi::c_void, c.as_ptr(), buf.as_mut_ptr(), 16) };
        let n = usize::try_from(n).map_err(|_| format!("fake query {what:?} failed"))?;
        Ok(buf.iter().take(n.min(16)).map(|v| f64::from(*v)).collect())
    }
}
