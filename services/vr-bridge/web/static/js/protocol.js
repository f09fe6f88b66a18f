// The bridge's binary frame format, version 1 (see src/wire.rs, the Rust side of it).
// Every message: u8 version, u8 kind, u16 reserved, u32 payload length, payload; little-endian.
// Arrays start on 4-byte boundaries, so the mesh buffers are read as typed-array views of the
// received buffer: no copy until they are written into the GPU buffers.

export const VERSION = 1;
export const HEADER_LEN = 8;
export const Kind = Object.freeze({
  Hello: 1, Robot: 2, Arm: 3, Hand: 4, Mesh: 5, Trial: 6, Status: 7, Forces: 8, ArmEvent: 9,
  Pong: 10, Control: 11, ControllerInput: 0x81, Ping: 0x82,
});
export const MESH_FLAG_PRIOR = 1, MESH_FLAG_NORMALS = 2, MESH_FLAG_VARIANCE = 4;
export const TRIAL_HAS_TARGET = 1, TRIAL_HAS_PRIOR = 2, TRIAL_HAS_RESULT = 4, TRIAL_SUCCESS = 8;
export const STATUS_LINK_KNOWN = 1, STATUS_DEGRADED = 2, STATUS_PROTECTIVE_STOP = 4,
  STATUS_EMERGENCY_STOP = 8, STATUS_CONTROLLER_INPUT = 16;
export const CONTROL_OWNER = 1, CONTROL_CLUTCH = 2;
export const INPUT_GRIP = 1, INPUT_TRACKED = 2;
export const CONTROLLER_INPUT_LEN = 40;

const utf8 = new TextDecoder();

export class FrameError extends Error {}

function readString(dv, buf, off) {
  const n = dv.getUint16(off, true);
  if (off + 2 + n > dv.byteLength) throw new FrameError('string past the end');
  return [utf8.decode(new Uint8Array(buf, off + 2, n)), off + 2 + n];
}

// Splits a message into [kind, DataView of the whole message]; throws on a bad header.
export function header(buf) {
  if (buf.byteLength < HEADER_LEN) throw new FrameError('short frame');
  const dv = new DataView(buf);
  if (dv.getUint8(0) !== VERSION) throw new FrameError(`version ${dv.getUint8(0)}`);
  const len = dv.getUint32(4, true);
  if (len !== buf.byteLength - HEADER_LEN) throw new FrameError(`length ${len} vs ${buf.byteLength - HEADER_LEN}`);
  return [dv.getUint8(1), dv];
}

export function decodeJson(buf) {
  return JSON.parse(utf8.decode(new Uint8Array(buf, HEADER_LEN)));
}

// Arm / hand joints: i64 stamp, u32 mode, u32 n, f32[n].
export function decodeJoints(buf, dv) {
  const n = dv.getUint32(HEADER_LEN + 12, true);
  if (HEADER_LEN + 16 + 4 * n !== buf.byteLength) throw new FrameError('joint count');
  return {
    stampNs: dv.getBigInt64(HEADER_LEN, true),
    mode: dv.getUint32(HEADER_LEN + 8, true),
    positions: new Float32Array(buf, HEADER_LEN + 16, n),
  };
}

export function decodeMesh(buf, dv) {
  const o = HEADER_LEN;
  const flags = dv.getUint32(o + 24, true);
  const nv = dv.getUint32(o + 28, true);
  const ni = dv.getUint32(o + 32, true);
  let off = o + 64;
  const take = (Type, n) => {
    if (off + 4 * n > buf.byteLength) throw new FrameError('mesh array past the end');
    const a = new Type(buf, off, n);
    off += 4 * n;
    return a;
  };
  const vertices = take(Float32Array, 3 * nv);
  const normals = flags & MESH_FLAG_NORMALS ? take(Float32Array, 3 * nv) : null;
  const variance = flags & MESH_FLAG_VARIANCE ? take(Float32Array, nv) : null;
  const indices = take(Uint32Array, ni);
  if (off !== buf.byteLength) throw new FrameError('mesh trailing bytes');
  return {
    revision: dv.getBigUint64(o, true),
    stampNs: dv.getBigInt64(o + 8, true),
    seq: dv.getBigUint64(o + 16, true),
    isPrior: (flags & MESH_FLAG_PRIOR) !== 0,
    vertexCount: nv,
    indexCount: ni,
    contactCount: dv.getUint32(o + 36, true),
    priorCenter: [dv.getFloat32(o + 40, true), dv.getFloat32(o + 44, true), dv.getFloat32(o + 48, true)],
    priorRadius: dv.getFloat32(o + 52, true),
    varianceRange: [dv.getFloat32(o + 56, true), dv.getFloat32(o + 60, true)],
    vertices, normals, variance, indices,
  };
}

export function decodeTrial(buf, dv) {
  const o = HEADER_LEN;
  const f = (i) => dv.getFloat32(o + i, true);
  const [trialId] = readString(dv, buf, o + 100);
  const flags = dv.getUint32(o + 80, true);
  return {
    phase: dv.getUint32(o, true),
    object: dv.getUint32(o + 4, true),
    index: dv.getUint32(o + 8, true),
    total: dv.getUint32(o + 12, true),
    remaining: f(16),
    duration: f(20),
    targetPosition: [f(24), f(28), f(32)],
    targetOrientation: [f(36), f(40), f(44), f(48)],
    footprint: [f(52), f(56), f(60)],
    priorCenter: [f(64), f(68), f(72)],
    priorRadius: f(76),
    flags,
    hasTarget: (flags & TRIAL_HAS_TARGET) !== 0,
    hasPrior: (flags & TRIAL_HAS_PRIOR) !== 0,
    failure: dv.getUint32(o + 84, true),
    result: { positionErrorCm: f(88), orientationErrorDeg: f(92), completionS: f(96),
      present: (flags & TRIAL_HAS_RESULT) !== 0, success: (flags & TRIAL_SUCCESS) !== 0 },
    trialId,
  };
}

export function decodeStatus(buf, dv) {
  const o = HEADER_LEN;
  const flags = dv.getUint32(o + 8, true);
  let off = o + 40;
  const n = dv.getUint16(off, true);
  off += 2;
  const stale = [];
  for (let i = 0; i < n; i++) {
    let s;
    [s, off] = readString(dv, buf, off);
    stale.push(s);
  }
  const [lastEvent] = readString(dv, buf, off);
  return {
    rttMs: flags & STATUS_LINK_KNOWN ? [dv.getFloat32(o, true), dv.getFloat32(o + 4, true)] : null,
    linkDegraded: (flags & STATUS_DEGRADED) !== 0,
    protectiveStop: (flags & STATUS_PROTECTIVE_STOP) !== 0,
    emergencyStop: (flags & STATUS_EMERGENCY_STOP) !== 0,
    controllerInput: (flags & STATUS_CONTROLLER_INPUT) !== 0,
    armMode: dv.getUint32(o + 12, true),
    clients: dv.getUint32(o + 16, true),
    agesS: [0, 1, 2, 3].map((i) => dv.getFloat32(o + 24 + 4 * i, true)),
    stale,
    lastEvent,
  };
}

export function decodeForces(buf, dv) {
  const o = HEADER_LEN;
  return {
    forces: [0, 1, 2, 3].map((i) => dv.getFloat32(o + 4 * i, true)),
    contactBits: dv.getUint32(o + 16, true),
    stale: dv.getUint32(o + 20, true) !== 0,
  };
}

export function decodeArmEvent(buf, dv) {
  const o = HEADER_LEN;
  const [detail] = readString(dv, buf, o + 16);
  return { kind: dv.getUint32(o, true), stampNs: dv.getBigInt64(o + 8, true), detail };
}

export function decodePong(buf, dv) {
  return { token: dv.getBigUint64(HEADER_LEN, true), serverNs: dv.getBigInt64(HEADER_LEN + 8, true) };
}

export function decodeControl(buf, dv) {
  return { flags: dv.getUint32(HEADER_LEN, true), rejected: Number(dv.getBigUint64(HEADER_LEN + 4, true)) };
}

// Preallocated encoders (sent many times a second: no allocation per message).
export class ControllerEncoder {
  constructor() {
    this.buffer = new ArrayBuffer(HEADER_LEN + CONTROLLER_INPUT_LEN);
    this.dv = new DataView(this.buffer);
    this.dv.setUint8(0, VERSION);
    this.dv.setUint8(1, Kind.ControllerInput);
    this.dv.setUint16(2, 0, true);
    this.dv.setUint32(4, CONTROLLER_INPUT_LEN, true);
    this.seq = 0;
  }
  // position: [x,y,z] m, quaternion: [x,y,z,w], both in the robot's base frame.
  encode(grip, tracked, trigger, px, py, pz, qx, qy, qz, qw) {
    const dv = this.dv;
    this.seq = (this.seq + 1) >>> 0;
    dv.setUint32(8, this.seq, true);
    dv.setUint32(12, (grip ? INPUT_GRIP : 0) | (tracked ? INPUT_TRACKED : 0), true);
    dv.setFloat32(16, Math.min(1, Math.max(0, trigger)), true);
    dv.setFloat32(20, px, true); dv.setFloat32(24, py, true); dv.setFloat32(28, pz, true);
    dv.setFloat32(32, qx, true); dv.setFloat32(36, qy, true); dv.setFloat32(40, qz, true); dv.setFloat32(44, qw, true);
    return this.buffer;
  }
}

export function encodePing(token) {
  const b = new ArrayBuffer(HEADER_LEN + 8);
  const dv = new DataView(b);
  dv.setUint8(0, VERSION);
  dv.setUint8(1, Kind.Ping);
  dv.setUint32(4, 8, true);
  dv.setBigUint64(8, BigInt(token), true);
  return b;
}
