//! The vendor's C library, loaded at run time, behind a safe interface.
//!
//! Signatures follow the public `VirtuoseAPI.h` (v4.x declares every call as a plain
//! `extern` function; `VirtContext` is `void *`; enums are passed as `int`). Every symbol the
//! drivers use is resolved when the library is loaded, so an incompatible library fails once,
//! up front, with the path and the names of the missing symbols — never in the middle of a
//! control loop. This is the only module with `unsafe` code in the crate.

#![allow(unsafe_code)]

use std::{
    ffi::{CStr, CString, c_char, c_float, c_int, c_void},
    path::{Path, PathBuf},
    ptr::NonNull,
    sync::Arc,
};

use crate::error::DeviceError;

type Ctx = *mut c_void;

/// Every symbol the Virtuose and HGlove drivers call.
pub const REQUIRED_SYMBOLS: [&str; 21] = [
    "virtOpen",
    "virtClose",
    "virtGetErrorCode",
    "virtGetErrorMessage",
    "virtSetCommandType",
    "virtSetTimeStep",
    "virtSetIndexingMode",
    "virtSetForceFactor",
    "virtSetSpeedFactor",
    "virtSaturateTorque",
    "virtSetPowerOn",
    "virtGetPowerOn",
    "virtGetPosition",
    "virtGetPhysicalPosition",
    "virtGetSpeed",
    "virtSetForce",
    "virtGetDeadMan",
    "virtGetEmergencyStop",
    "virtGetButton",
    "virtGetArticularPosition",
    "virtSetArticularForce",
];

/// Room for array outputs. The header documents 7 floats for poses, 6 for speeds; the number
/// of articular values depends on the device, so reads go into a buffer larger than any
/// device's axis count, never into one sized by our guess.
const OUT_FLOATS: usize = 32;

struct Symbols {
    open: unsafe extern "C" fn(*const c_char) -> Ctx,
    close: unsafe extern "C" fn(Ctx) -> c_int,
    get_error_code: unsafe extern "C" fn(Ctx) -> c_int,
    get_error_message: unsafe extern "C" fn(c_int) -> *mut c_char,
    set_command_type: unsafe extern "C" fn(Ctx, c_int) -> c_int,
    set_time_step: unsafe extern "C" fn(Ctx, c_float) -> c_int,
    set_indexing_mode: unsafe extern "C" fn(Ctx, c_int) -> c_int,
    set_force_factor: unsafe extern "C" fn(Ctx, c_float) -> c_int,
    set_speed_factor: unsafe extern "C" fn(Ctx, c_float) -> c_int,
    saturate_torque: unsafe extern "C" fn(Ctx, c_float, c_float) -> c_int,
    set_power_on: unsafe extern "C" fn(Ctx, c_int) -> c_int,
    get_power_on: unsafe extern "C" fn(Ctx, *mut c_int) -> c_int,
    get_position: unsafe extern "C" fn(Ctx, *mut c_float) -> c_int,
    get_physical_position: unsafe extern "C" fn(Ctx, *mut c_float) -> c_int,
    get_speed: unsafe extern "C" fn(Ctx, *mut c_float) -> c_int,
    set_force: unsafe extern "C" fn(Ctx, *mut c_float) -> c_int,
    get_dead_man: unsafe extern "C" fn(Ctx, *mut c_int) -> c_int,
    get_emergency_stop: unsafe extern "C" fn(Ctx, *mut c_int) -> c_int,
    get_button: unsafe extern "C" fn(Ctx, c_int, *mut c_int) -> c_int,
    get_articular_position: unsafe extern "C" fn(Ctx, *mut c_float) -> c_int,
    set_articular_force: unsafe extern "C" fn(Ctx, *mut c_float) -> c_int,
}

/// A loaded VirtuoseAPI library. Shared (`Arc`) by every device opened from it; it stays
/// loaded while any of them lives.
pub struct VirtuoseLibrary {
    path: PathBuf,
    sym: Symbols,
    // Declared last: dropped after nothing can call through `sym` any more.
    _lib: libloading::Library,
}

impl std::fmt::Debug for VirtuoseLibrary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "VirtuoseLibrary({})", self.path.display())
    }
}

impl VirtuoseLibrary {
    /// Loads the library at `path` and resolves every symbol of [`REQUIRED_SYMBOLS`].
    pub fn load(path: &Path) -> Result<Arc<Self>, DeviceError> {
        // SAFETY: loading a shared library runs its initialisers. The path is the user's
        // configured VirtuoseAPI (or the fake of this repository); that is the trust we give it.
        let lib = unsafe { libloading::Library::new(path) }
            .map_err(|e| DeviceError::LibraryLoad { path: path.to_owned(), reason: e.to_string() })?;
        let missing: Vec<&'static str> = REQUIRED_SYMBOLS
            .iter()
            .copied()
            .filter(|name| {
                // SAFETY: only probing for presence; the pointer is not used.
                unsafe { lib.get::<*const c_void>(name.as_bytes()) }.is_err()
            })
            .collect();
        if let Some((first, others)) = missing.split_first() {
            return Err(DeviceError::MissingSymbol { path: path.to_owned(), symbol: first, others: others.to_vec() });
        }
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the symbol exists (checked above) and has the C signature of the
                // public header, which is the type of the field it is stored in.
                *unsafe { lib.get($name.as_bytes()) }.map_err(|e| DeviceError::LibraryLoad {
                    path: path.to_owned(),
                    reason: format!("{}: {e}", $name),
                })?
            };
        }
        let sym = Symbols {
            open: sym!("virtOpen"),
            close: sym!("virtClose"),
            get_error_code: sym!("virtGetErrorCode"),
            get_error_message: sym!("virtGetErrorMessage"),
            set_command_type: sym!("virtSetCommandType"),
            set_time_step: sym!("virtSetTimeStep"),
            set_indexing_mode: sym!("virtSetIndexingMode"),
            set_force_factor: sym!("virtSetForceFactor"),
            set_speed_factor: sym!("virtSetSpeedFactor"),
            saturate_torque: sym!("virtSaturateTorque"),
            set_power_on: sym!("virtSetPowerOn"),
            get_power_on: sym!("virtGetPowerOn"),
            get_position: sym!("virtGetPosition"),
            get_physical_position: sym!("virtGetPhysicalPosition"),
            get_speed: sym!("virtGetSpeed"),
            set_force: sym!("virtSetForce"),
            get_dead_man: sym!("virtGetDeadMan"),
            get_emergency_stop: sym!("virtGetEmergencyStop"),
            get_button: sym!("virtGetButton"),
            get_articular_position: sym!("virtGetArticularPosition"),
            set_articular_force: sym!("virtSetArticularForce"),
        };
        Ok(Arc::new(Self { path: path.to_owned(), sym, _lib: lib }))
    }

    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn message(&self, code: c_int) -> String {
        // SAFETY: header signature; the returned pointer is a static C string or NULL.
        let ptr = unsafe { (self.sym.get_error_message)(code) };
        if ptr.is_null() {
            return "no message".into();
        }
        // SAFETY: non-null, NUL-terminated, owned by the library (we copy it at once).
        unsafe { CStr::from_ptr(ptr) }.to_string_lossy().into_owned()
    }
}

/// One open device (`VirtContext`). Closed on drop. Used from one thread at a time.
pub struct Context {
    ptr: NonNull<c_void>,
    lib: Arc<VirtuoseLibrary>,
    address: String,
}

// SAFETY: a context is an opaque handle that the vendor's API lets any one thread use at a
// time; `Context` is not `Sync`, so it is never used from two threads at once.
unsafe impl Send for Context {}

impl std::fmt::Debug for Context {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Context({} via {})", self.address, self.lib.path.display())
    }
}

impl Context {
    /// `virtOpen(address)`.
    pub fn open(lib: &Arc<VirtuoseLibrary>, address: &str) -> Result<Self, DeviceError> {
        let c_address = CString::new(address).map_err(|_| DeviceError::BadAddress(address.to_owned()))?;
        // SAFETY: header signature; a valid C string that outlives the call.
        let raw = unsafe { (lib.sym.open)(c_address.as_ptr()) };
        match NonNull::new(raw) {
            Some(ptr) => Ok(Self { ptr, lib: Arc::clone(lib), address: address.to_owned() }),
            None => {
                // SAFETY: the header documents virtGetErrorCode(NULL) for a failed open.
                let code = unsafe { (lib.sym.get_error_code)(std::ptr::null_mut()) };
                Err(DeviceError::Open { address: address.to_owned(), code, message: lib.message(code) })
            }
        }
    }

    #[must_use]
    pub fn address(&self) -> &str {
        &self.address
    }

    /// The raw `VirtContext` as an integer, for diagnostics and for the fake library's
    /// fault-injection calls in tests. Never dereferenced here.
    #[must_use]
    pub fn raw(&self) -> usize {
        self.ptr.as_ptr() as usize
    }

    fn check(&self, call: &'static str, rc: c_int) -> Result<(), DeviceError> {
        if rc == 0 {
            return Ok(());
        }
        // SAFETY: header signature; our context is open.
        let code = unsafe { (self.lib.sym.get_error_code)(self.ptr.as_ptr()) };
        Err(DeviceError::Call { call, device: self.address.clone(), code, message: self.lib.message(code) })
    }

    fn ctx(&self) -> Ctx {
        self.ptr.as_ptr()
    }

    pub fn set_command_type(&mut self, command_type: i32) -> Result<(), DeviceError> {
        // SAFETY (this and every call below): header signature, an open context, and output
        // buffers at least as large as the call writes.
        let rc = unsafe { (self.lib.sym.set_command_type)(self.ctx(), command_type) };
        self.check("virtSetCommandType", rc)
    }

    pub fn set_time_step(&mut self, step_s: f32) -> Result<(), DeviceError> {
        let rc = unsafe { (self.lib.sym.set_time_step)(self.ctx(), step_s) };
        self.check("virtSetTimeStep", rc)
    }

    pub fn set_indexing_mode(&mut self, mode: i32) -> Result<(), DeviceError> {
        let rc = unsafe { (self.lib.sym.set_indexing_mode)(self.ctx(), mode) };
        self.check("virtSetIndexingMode", rc)
    }

    pub fn set_force_factor(&mut self, factor: f32) -> Result<(), DeviceError> {
        let rc = unsafe { (self.lib.sym.set_force_factor)(self.ctx(), factor) };
        self.check("virtSetForceFactor", rc)
    }

    pub fn set_speed_factor(&mut self, factor: f32) -> Result<(), DeviceError> {
        let rc = unsafe { (self.lib.sym.set_speed_factor)(self.ctx(), factor) };
        self.check("virtSetSpeedFactor", rc)
    }

    pub fn saturate_torque(&mut self, force_n: f32, moment_nm: f32) -> Result<(), DeviceError> {
        let rc = unsafe { (self.lib.sym.saturate_torque)(self.ctx(), force_n, moment_nm) };
        self.check("virtSaturateTorque", rc)
    }

    pub fn set_power_on(&mut self, on: bool) -> Result<(), DeviceError> {
        let rc = unsafe { (self.lib.sym.set_power_on)(self.ctx(), c_int::from(on)) };
        self.check("virtSetPowerOn", rc)
    }

    pub fn power_on(&mut self) -> Result<bool, DeviceError> {
        let mut v: c_int = 0;
        let rc = unsafe { (self.lib.sym.get_power_on)(self.ctx(), &mut v) };
        self.check("virtGetPowerOn", rc).map(|()| v != 0)
    }

    fn get_floats<const N: usize>(
        &mut self,
        call: &'static str,
        f: unsafe extern "C" fn(Ctx, *mut c_float) -> c_int,
    ) -> Result<[f64; N], DeviceError> {
        let mut buf = [0.0 as c_float; OUT_FLOATS];
        let rc = unsafe { f(self.ctx(), buf.as_mut_ptr()) };
        self.check(call, rc)?;
        let mut out = [0.0; N];
        for (o, b) in out.iter_mut().zip(buf.iter()) {
            *o = f64::from(*b);
        }
        Ok(out)
    }

    /// Indexed pose, x y z qx qy qz qw.
    pub fn position(&mut self) -> Result<[f64; 7], DeviceError> {
        self.get_floats("virtGetPosition", self.lib.sym.get_position)
    }

    pub fn physical_position(&mut self) -> Result<[f64; 7], DeviceError> {
        self.get_floats("virtGetPhysicalPosition", self.lib.sym.get_physical_position)
    }

    /// vx vy vz wx wy wz.
    pub fn speed(&mut self) -> Result<[f64; 6], DeviceError> {
        self.get_floats("virtGetSpeed", self.lib.sym.get_speed)
    }

    /// The first `N` articular positions.
    pub fn articular_position<const N: usize>(&mut self) -> Result<[f64; N], DeviceError> {
        self.get_floats("virtGetArticularPosition", self.lib.sym.get_articular_position)
    }

    pub fn set_force(&mut self, wrench: &[f64; 6]) -> Result<(), DeviceError> {
        let mut buf = wrench.map(|v| v as c_float);
        let rc = unsafe { (self.lib.sym.set_force)(self.ctx(), buf.as_mut_ptr()) };
        self.check("virtSetForce", rc)
    }

    /// Articular forces, one per axis (`forces.len()` is the device's axis count).
    pub fn set_articular_force(&mut self, forces: &[f64]) -> Result<(), DeviceError> {
        let mut buf = [0.0 as c_float; OUT_FLOATS];
        for (b, f) in buf.iter_mut().zip(forces) {
            *b = *f as c_float;
        }
        let rc = unsafe { (self.lib.sym.set_articular_force)(self.ctx(), buf.as_mut_ptr()) };
        self.check("virtSetArticularForce", rc)
    }

    fn get_int(
        &mut self,
        call: &'static str,
        f: unsafe extern "C" fn(Ctx, *mut c_int) -> c_int,
    ) -> Result<bool, DeviceError> {
        let mut v: c_int = 0;
        let rc = unsafe { f(self.ctx(), &mut v) };
        self.check(call, rc).map(|()| v != 0)
    }

    pub fn dead_man(&mut self) -> Result<bool, DeviceError> {
        self.get_int("virtGetDeadMan", self.lib.sym.get_dead_man)
    }

    pub fn emergency_stop(&mut self) -> Result<bool, DeviceError> {
        self.get_int("virtGetEmergencyStop", self.lib.sym.get_emergency_stop)
    }

    pub fn button(&mut self, number: i32) -> Result<bool, DeviceError> {
        let mut v: c_int = 0;
        let rc = unsafe { (self.lib.sym.get_button)(self.ctx(), number, &mut v) };
        self.check("virtGetButton", rc).map(|()| v != 0)
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        // SAFETY: header signature; the context is open and is never used after this.
        let rc = unsafe { (self.lib.sym.close)(self.ctx()) };
        if rc != 0 {
            tracing::warn!(device = %self.address, "virtClose failed: {}", rc);
        }
    }
}
