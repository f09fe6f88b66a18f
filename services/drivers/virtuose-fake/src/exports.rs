//! The C symbols, with the signatures of the public `VirtuoseAPI.h` (v4.x declares them as
//! plain `extern` functions; enums are passed as `int`). Every call returns 0 on success and
//! -1 on failure, the code being then available from `virtGetErrorCode`.
//!
//! A context is a pointer to a boxed device. Pointers are checked against the set of open
//! contexts before use, so a stale or garbage context is an error code, not a crash.

use std::{
    ffi::{CStr, c_char, c_float, c_int, c_void},
    sync::{
        Mutex,
        atomic::{AtomicI32, Ordering},
    },
};

use crate::device::{FakeDevice, codes};

type Ctx = *mut c_void;

static LIVE: Mutex<Vec<usize>> = Mutex::new(Vec::new());
static LAST_GLOBAL_ERROR: AtomicI32 = AtomicI32::new(0);

const OK: c_int = 0;
const FAIL: c_int = -1;

fn fail_global(code: i32) -> c_int {
    LAST_GLOBAL_ERROR.store(code, Ordering::Relaxed);
    FAIL
}

/// Runs `f` on the device behind `vc`, stepping its dynamics first. `f` returns an error code.
fn with_device(vc: Ctx, f: impl FnOnce(&mut FakeDevice) -> i32) -> c_int {
    let addr = vc as usize;
    let live = LIVE.lock().unwrap_or_else(|p| p.into_inner());
    if addr == 0 || !live.contains(&addr) {
        drop(live);
        return fail_global(codes::INVALID_CONTEXT);
    }
    // SAFETY: `addr` is in LIVE, so it came from `Box::into_raw` in `virtOpen` and has not
    // been freed (`virtClose` removes it under the same lock before freeing). LIVE stays
    // locked until the call returns, so a concurrent close cannot free it while it is used.
    let cell = unsafe { &*(addr as *const Mutex<FakeDevice>) };
    let mut dev = cell.lock().unwrap_or_else(|p| p.into_inner());
    if dev.faults.unresponsive {
        dev.last_error = codes::TIME_OUT;
        return FAIL;
    }
    dev.step();
    let code = f(&mut dev);
    dev.last_error = code;
    if code == codes::NO_ERROR { OK } else { FAIL }
}

/// Writes `values` to the C array `out` of `n` floats.
fn write_floats(out: *mut c_float, values: &[f32]) -> i32 {
    if out.is_null() {
        return codes::INCORRECT_VALUE;
    }
    for (i, v) in values.iter().enumerate() {
        // SAFETY: the API contract: the caller passes an array of at least `values.len()`
        // floats for this call (7 for positions, 6 for speeds and forces, 3 articular).
        unsafe { out.add(i).write(*v) };
    }
    codes::NO_ERROR
}

fn read_floats<const N: usize>(input: *const c_float) -> Option<[f64; N]> {
    if input.is_null() {
        return None;
    }
    let mut out = [0.0; N];
    for (i, slot) in out.iter_mut().enumerate() {
        // SAFETY: the API contract: the caller passes an array of N floats.
        *slot = f64::from(unsafe { input.add(i).read() });
    }
    Some(out)
}

fn write_int(out: *mut c_int, value: c_int) -> i32 {
    if out.is_null() {
        return codes::INCORRECT_VALUE;
    }
    // SAFETY: a non-null pointer to an int, as the API contract says.
    unsafe { out.write(value) };
    codes::NO_ERROR
}

#[unsafe(no_mangle)]
pub extern "C" fn virtOpen(name: *const c_char) -> Ctx {
    if name.is_null() {
        fail_global(codes::INCORRECT_VALUE);
        return std::ptr::null_mut();
    }
    // SAFETY: a non-null, NUL-terminated C string, as the API contract says.
    let address = unsafe { CStr::from_ptr(name) }.to_string_lossy().into_owned();
    let dev = FakeDevice::new(&address);
    if dev.faults.fail_open {
        fail_global(codes::COMMUNICATION_FAILURE);
        return std::ptr::null_mut();
    }
    let ptr = Box::into_raw(Box::new(Mutex::new(dev)));
    LIVE.lock().unwrap_or_else(|p| p.into_inner()).push(ptr as usize);
    ptr.cast()
}

#[unsafe(no_mangle)]
pub extern "C" fn virtClose(vc: Ctx) -> c_int {
    let addr = vc as usize;
    let mut live = LIVE.lock().unwrap_or_else(|p| p.into_inner());
    let Some(i) = live.iter().position(|a| *a == addr) else {
        drop(live);
        return fail_global(codes::INVALID_CONTEXT);
    };
    live.swap_remove(i);
    // SAFETY: it was in LIVE (from Box::into_raw) and is now removed under the lock, so no
    // other call can reach it; this is the one place that frees it.
    drop(unsafe { Box::from_raw(addr as *mut Mutex<FakeDevice>) });
    OK
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetErrorCode(vc: Ctx) -> c_int {
    if vc.is_null() {
        return LAST_GLOBAL_ERROR.load(Ordering::Relaxed);
    }
    let addr = vc as usize;
    let live = LIVE.lock().unwrap_or_else(|p| p.into_inner());
    if !live.contains(&addr) {
        return codes::INVALID_CONTEXT;
    }
    // SAFETY: in LIVE under the lock (see `with_device`).
    let cell = unsafe { &*(addr as *const Mutex<FakeDevice>) };
    cell.lock().unwrap_or_else(|p| p.into_inner()).last_error
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetErrorMessage(code: c_int) -> *mut c_char {
    let msg: &'static CStr = match code {
        codes::NO_ERROR => c"no error",
        codes::COMMUNICATION_FAILURE => c"communication failure (fake)",
        codes::INVALID_CONTEXT => c"invalid context (fake)",
        codes::TIME_OUT => c"time out: the device does not answer (fake)",
        codes::INCORRECT_VALUE => c"incorrect value (fake)",
        codes::SYNTAX_ERROR => c"syntax error (fake)",
        codes::WRONG_MODE => c"wrong mode (fake)",
        _ => c"unknown error (fake)",
    };
    msg.as_ptr().cast_mut()
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetCommandType(vc: Ctx, command_type: c_int) -> c_int {
    with_device(vc, |d| {
        d.command_type = command_type;
        codes::NO_ERROR
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetTimeStep(vc: Ctx, step: c_float) -> c_int {
    with_device(vc, |d| {
        if !(step.is_finite() && step > 0.0) {
            return codes::INCORRECT_VALUE;
        }
        d.time_step_s = step;
        codes::NO_ERROR
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetIndexingMode(vc: Ctx, mode: c_int) -> c_int {
    with_device(vc, |d| {
        d.indexing_mode = mode;
        codes::NO_ERROR
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetForceFactor(vc: Ctx, factor: c_float) -> c_int {
    with_device(vc, |d| {
        if !factor.is_finite() {
            return codes::INCORRECT_VALUE;
        }
        d.force_factor = factor;
        codes::NO_ERROR
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetSpeedFactor(vc: Ctx, factor: c_float) -> c_int {
    with_device(vc, |d| {
        if !factor.is_finite() {
            return codes::INCORRECT_VALUE;
        }
        d.speed_factor = factor;
        codes::NO_ERROR
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSaturateTorque(vc: Ctx, force_threshold: c_float, moment_threshold: c_float) -> c_int {
    with_device(vc, |d| {
        if !(force_threshold >= 0.0 && moment_threshold >= 0.0) {
            return codes::INCORRECT_VALUE;
        }
        d.force_saturation_n = force_threshold;
        d.torque_saturation_nm = moment_threshold;
        codes::NO_ERROR
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetPowerOn(vc: Ctx, power: c_int) -> c_int {
    with_device(vc, |d| {
        d.power = power != 0;
        if !d.power {
            d.applied = [0.0; 6];
        }
        codes::NO_ERROR
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetPowerOn(vc: Ctx, power: *mut c_int) -> c_int {
    with_device(vc, |d| write_int(power, c_int::from(d.power)))
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetPosition(vc: Ctx, pos: *mut c_float) -> c_int {
    with_device(vc, |d| write_floats(pos, &d.pose()))
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetPhysicalPosition(vc: Ctx, pos: *mut c_float) -> c_int {
    with_device(vc, |d| write_floats(pos, &d.pose()))
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetSpeed(vc: Ctx, speed: *mut c_float) -> c_int {
    with_device(vc, |d| write_floats(speed, &d.speed()))
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetForce(vc: Ctx, force: *mut c_float) -> c_int {
    with_device(vc, |d| match read_floats::<6>(force) {
        Some(w) if w.iter().all(|v| v.is_finite()) => {
            d.set_force(w);
            codes::NO_ERROR
        }
        _ => codes::INCORRECT_VALUE,
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetArticularPosition(vc: Ctx, pos: *mut c_float) -> c_int {
    with_device(vc, |d| {
        let a = if d.faults.nan_position { [f32::NAN; 3] } else { d.finger_rad.map(|v| v as f32) };
        write_floats(pos, &a)
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtSetArticularForce(vc: Ctx, force: *mut c_float) -> c_int {
    with_device(vc, |d| match read_floats::<3>(force) {
        Some(f) if f.iter().all(|v| v.is_finite()) => {
            d.articular_force = f;
            codes::NO_ERROR
        }
        _ => codes::INCORRECT_VALUE,
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetDeadMan(vc: Ctx, dead_man: *mut c_int) -> c_int {
    with_device(vc, |d| write_int(dead_man, c_int::from(d.dead_man)))
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetEmergencyStop(vc: Ctx, emergency_stop: *mut c_int) -> c_int {
    with_device(vc, |d| write_int(emergency_stop, c_int::from(d.emergency_stop)))
}

#[unsafe(no_mangle)]
pub extern "C" fn virtGetButton(vc: Ctx, button: c_int, state: *mut c_int) -> c_int {
    with_device(vc, |d| match usize::try_from(button).ok().and_then(|i| d.buttons.get(i)) {
        Some(pressed) => write_int(state, c_int::from(*pressed)),
        None => codes::INCORRECT_VALUE,
    })
}

/// Fake only: a text command (operator input or a fault), see [`FakeDevice::command`].
#[unsafe(no_mangle)]
pub extern "C" fn virtFakeCommand(vc: Ctx, command: *const c_char) -> c_int {
    if command.is_null() {
        return fail_global(codes::INCORRECT_VALUE);
    }
    // SAFETY: a non-null, NUL-terminated C string.
    let text = unsafe { CStr::from_ptr(command) }.to_string_lossy().into_owned();
    // Commands also reach an unresponsive device (that is how a test heals it).
    let addr = vc as usize;
    let live = LIVE.lock().unwrap_or_else(|p| p.into_inner());
    if !live.contains(&addr) {
        drop(live);
        return fail_global(codes::INVALID_CONTEXT);
    }
    // SAFETY: in LIVE under the lock (see `with_device`).
    let cell = unsafe { &*(addr as *const Mutex<FakeDevice>) };
    let mut dev = cell.lock().unwrap_or_else(|p| p.into_inner());
    dev.step();
    if dev.command(&text) == codes::NO_ERROR { OK } else { FAIL }
}

/// Fake only: reads a named quantity into `out` (at most `n` floats); returns how many
/// values the quantity has, or -1 for an unknown name.
#[unsafe(no_mangle)]
pub extern "C" fn virtFakeQuery(vc: Ctx, what: *const c_char, out: *mut c_float, n: c_int) -> c_int {
    if what.is_null() || out.is_null() {
        return fail_global(codes::INCORRECT_VALUE);
    }
    // SAFETY: a non-null, NUL-terminated C string.
    let name = unsafe { CStr::from_ptr(what) }.to_string_lossy().into_owned();
    let mut count: c_int = FAIL;
    let capacity = usize::try_from(n).unwrap_or(0);
    let addr = vc as usize;
    let live = LIVE.lock().unwrap_or_else(|p| p.into_inner());
    if !live.contains(&addr) {
        drop(live);
        return fail_global(codes::INVALID_CONTEXT);
    }
    // SAFETY: in LIVE under the lock (see `with_device`).
    let cell = unsafe { &*(addr as *const Mutex<FakeDevice>) };
    let mut dev = cell.lock().unwrap_or_else(|p| p.into_inner());
    dev.step();
    if let Some(values) = dev.query(&name) {
        let shown: Vec<f32> = values.iter().take(capacity).map(|v| *v as f32).collect();
        write_floats(out, &shown);
        count = c_int::try_from(values.len()).unwrap_or(c_int::MAX);
    }
    count
}
