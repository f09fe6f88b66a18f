// The operator's scene: a grey table, the semi-transparent robot posed from the live joint
// states, the red prior hemisphere replaced by the GP mesh coloured by variance, the green
// target marker, the trial's countdowns and a latency / health panel. Desktop: mouse orbit.
// Headset: an immersive-vr session from a fixed viewpoint next to the robot's shoulder that
// the operator can re-centre; optionally the controllers command the arm and hand.
//
// Robot-frame content lives under `root`, which turns ROS's z-up into three's y-up.
// window.__vr exposes the page's own state (for the browser test and for debugging).
import * as THREE from 'three';
import { OrbitControls } from './vendor/three/addons/controls/OrbitControls.js';
import * as P from './protocol.js';
import { Robot } from './robot.js';
import { GpMesh } from './gpmesh.js';
import { Panel, formatCountdown } from './panels.js';

const PHASES = ['unspecified', 'idle', 'explore', 'refine', 'pick & place', 'scoring', 'resetting', 'done'];
const ARM_MODES = ['unspecified', 'disconnected', 'idle', 'running', 'holding', 'stopped', 'protective stop', 'emergency stop'];
const GREEN = '#2bd96b', BLUE = '#3d8bff';

const state = {
  connected: false, connects: 0, hello: null, robotError: null,
  frames: {}, decodeErrors: 0, bytes: 0,
  table: { visible: false },
  robot: { links: 0, shapes: 0, poses: 0, armStamp: 0, handStamp: 0, visible: false },
  prior: { visible: false, center: null, radius: 0 },
  mesh: { visible: false, revision: -1, vertices: 0, triangles: 0, isPrior: true, varianceMin: NaN, varianceMax: NaN, rebuilds: 0, uploads: 0, received: 0 },
  target: { visible: false, position: null, footprint: null },
  trial: { received: 0, phase: 0, phaseName: '', remaining: 0, countdownText: '', countdownColor: '', trialId: '' },
  status: null, control: { flags: 0, rejected: 0 }, events: [],
  render: { frames: 0, xrFrames: 0, fps: 0, maxFrameMs: 0 },
  xr: { supported: false, active: false, mode: null, frames: 0, recenters: 0, inputsSent: 0, errors: [] },
  errors: [],
  pingMs: null,
};
window.__vr = state;
window.addEventListener('error', (e) => state.errors.push(String(e.message || e)));
window.addEventListener('unhandledrejection', (e) => state.errors.push(String(e.reason)));

// ---------------------------------------------------------------- scene
const canvas = document.getElementById('scene');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.xr.enabled = true;
renderer.xr.setReferenceSpaceType('local');
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1b1f27);
scene.add(new THREE.HemisphereLight(0xffffff, 0x404048, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(1, 3, 2);
scene.add(sun);
const camera = new THREE.PerspectiveCamera(60, window.innerWidth / window.innerHeight, 0.02, 50);
const root = new THREE.Group();
root.name = 'robot-base-frame';
root.rotation.x = -Math.PI / 2;
scene.add(root);

const ros = (v) => new THREE.Vector3(v[0], v[2], -v[1]); // ROS point → three world (root is fixed)

const table = new THREE.Mesh(
  new THREE.PlaneGeometry(1, 1),
  new THREE.MeshStandardMaterial({ color: 0x8a8a8a, roughness: 0.95, polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 }),
);
table.name = 'table';
table.visible = false;
root.add(table);

const prior = new THREE.Mesh(
  new THREE.SphereGeometry(1, 48, 16, 0, Math.PI * 2, 0, Math.PI / 2),
  new THREE.MeshStandardMaterial({ color: 0xe0231b, roughness: 0.6, transparent: true, opacity: 0.9 }),
);
prior.name = 'prior-hemisphere';
prior.rotation.x = Math.PI / 2; // three's +y half → the robot frame's +z half
prior.visible = false;
root.add(prior);

const gp = new GpMesh();
root.add(gp.mesh);

const target = new THREE.Group();
target.name = 'target';
const targetFill = new THREE.Mesh(new THREE.BoxGeometry(1, 1, 0.003),
  new THREE.MeshBasicMaterial({ color: 0x22d35a, transparent: true, opacity: 0.55 }));
const targetEdge = new THREE.LineSegments(new THREE.EdgesGeometry(new THREE.BoxGeometry(1, 1, 0.003)),
  new THREE.LineBasicMaterial({ color: 0x5bff8c }));
target.add(targetFill, targetEdge);
target.visible = false;
root.add(target);

let robot = null;
const countdown = new Panel('countdown-panel', 0.36, 0.12);
const statusPanel = new Panel('status-panel', 0.36, 0.2);
scene.add(countdown.mesh, statusPanel.mesh);

function placePanels() {
  // In front of the viewpoint, above the workspace, facing the eye.
  const s = state.hello.scene;
  const eye = ros(s.eye_m), look = ros(s.look_at_m);
  const dir = look.clone().sub(eye).normalize();
  const side = new THREE.Vector3().crossVectors(dir, new THREE.Vector3(0, 1, 0)).normalize();
  const at = eye.clone().addScaledVector(dir, 0.75).add(new THREE.Vector3(0, 0.12, 0));
  countdown.mesh.position.copy(at).addScaledVector(side, -0.2);
  statusPanel.mesh.position.copy(at).addScaledVector(side, 0.2);
  for (const p of [countdown.mesh, statusPanel.mesh]) p.lookAt(eye);
}

function applyHello(h) {
  state.hello = h;
  state.robotError = h.robot_error;
  const s = h.scene;
  table.scale.set(s.table_size_m[0], s.table_size_m[1], 1);
  table.position.set(s.table_center_m[0], s.table_center_m[1], s.table_height_m);
  table.visible = true;
  state.table.visible = true;
  setPrior(s.default_prior_center_m, s.default_prior_radius_m, false);
  resetView();
  placePanels();
  document.getElementById('controller-mode').textContent = h.controller.enabled ? 'controller input: ON' : '';
}

let priorFromTrial = false;
function setPrior(center, radius, fromTrial) {
  if (!(radius > 0)) return;
  if (priorFromTrial && !fromTrial) return;
  priorFromTrial = priorFromTrial || fromTrial;
  prior.position.set(center[0], center[1], center[2]);
  prior.scale.setScalar(radius);
  state.prior.center = [...center];
  state.prior.radius = radius;
  updatePriorVisibility();
}

function updatePriorVisibility() {
  // The red hemisphere until a reconstructed (non-prior) mesh replaces it.
  const showMesh = state.mesh.revision >= 0 && !gp.isPrior;
  prior.visible = state.prior.radius > 0 && !showMesh;
  gp.mesh.visible = showMesh;
  state.prior.visible = prior.visible;
  state.mesh.visible = gp.mesh.visible;
}

function applyRobot(desc) {
  if (robot) root.remove(robot.group);
  robot = null;
  state.robot.visible = false;
  if (!desc || !desc.links) return;
  robot = new Robot(desc, state.hello ? state.hello.scene.robot_opacity : 0.45);
  root.add(robot.group);
  state.robot.links = desc.links.length;
  state.robot.shapes = robot.shapeCount;
  state.robot.visible = robot.shapeCount > 0;
}

function applyMesh(m) {
  gp.update(m);
  if (m.priorRadius > 0) setPrior(m.priorCenter, m.priorRadius, false);
  Object.assign(state.mesh, {
    revision: gp.revision, vertices: gp.vertexCount, triangles: gp.triangleCount, isPrior: gp.isPrior,
    varianceMin: gp.varianceMin, varianceMax: gp.varianceMax, rebuilds: gp.rebuilds, uploads: gp.uploads,
  });
  state.mesh.received++;
  updatePriorVisibility();
}

let trialAt = 0; // performance.now() when the last trial message arrived
let trial = null;
function applyTrial(t) {
  trial = t;
  trialAt = performance.now();
  state.trial.received++;
  state.trial.phase = t.phase;
  state.trial.phaseName = PHASES[t.phase] || `phase ${t.phase}`;
  state.trial.trialId = t.trialId;
  state.trial.messageRemaining = t.remaining;
  if (t.hasPrior) setPrior(t.priorCenter, t.priorRadius, true);
  if (t.hasTarget) {
    const [x, y, z] = t.targetPosition, [qx, qy, qz, qw] = t.targetOrientation;
    target.position.set(x, y, z + 0.002);
    target.quaternion.set(qx, qy, qz, qw);
    target.scale.set(Math.max(t.footprint[0], 0.01), Math.max(t.footprint[1], 0.01), 1);
    state.target.position = [x, y, z];
    state.target.footprint = [t.footprint[0], t.footprint[1]];
  }
  target.visible = t.hasTarget;
  state.target.visible = t.hasTarget;
  drawCountdown();
}

function drawCountdown() {
  if (!trial) {
    countdown.draw([['waiting for the trial…', '#9aa4b2', 0.5]]);
    return;
  }
  // Count down locally between messages (they come at ~10 Hz) so the display is smooth.
  const remaining = Math.max(0, trial.remaining - (performance.now() - trialAt) / 1000);
  state.trial.remaining = remaining;
  let text = '', color = '#c9d1d9', sub = `trial ${trial.index}/${trial.total} · ${state.trial.phaseName}`;
  if (trial.phase === 3) { text = formatCountdown(remaining); color = GREEN; }
  else if (trial.phase === 4) { text = formatCountdown(remaining); color = BLUE; }
  else if (trial.phase === 2) { text = 'explore the red hemisphere'; }
  else if (trial.result.present) {
    text = trial.result.success ? `placed: ${trial.result.positionErrorCm.toFixed(1)} cm, ${trial.result.orientationErrorDeg.toFixed(1)}°` : 'failed';
    color = trial.result.success ? GREEN : '#ff6b5b';
  } else { text = state.trial.phaseName; }
  state.trial.countdownText = text;
  state.trial.countdownColor = color;
  countdown.draw([[text, color, 0.55], [sub, '#9aa4b2', 0.3]]);
}

function drawStatus() {
  const s = state.status;
  const lines = [];
  if (!state.connected) lines.push(['bridge disconnected', '#ff6b5b', 0.2]);
  else if (!s) lines.push(['waiting for status…', '#9aa4b2', 0.2]);
  if (s) {
    lines.push([s.rttMs ? `link RTT ${s.rttMs[0].toFixed(1)} ms (p99 ${s.rttMs[1].toFixed(1)})` : 'link RTT —',
      s.linkDegraded ? '#ffb347' : '#c9d1d9', 0.17]);
    if (s.emergencyStop) lines.push(['EMERGENCY STOP', '#ff3b30', 0.2]);
    else if (s.protectiveStop) lines.push(['PROTECTIVE STOP', '#ff3b30', 0.2]);
    else lines.push([`arm: ${ARM_MODES[s.armMode] || s.armMode}`, '#c9d1d9', 0.15]);
    lines.push([s.stale.length ? `stale: ${s.stale.map((k) => k.split('/').slice(2).join('/')).join(', ')}` : 'streams fresh',
      s.stale.length ? '#ffb347' : '#7ee787', 0.15]);
    if (s.lastEvent) lines.push([`last event: ${s.lastEvent}`, '#9aa4b2', 0.13]);
  }
  lines.push([`page ${state.pingMs === null ? '—' : state.pingMs.toFixed(0) + ' ms'} · ${state.render.fps.toFixed(0)} fps`, '#9aa4b2', 0.13]);
  statusPanel.draw(lines, s && (s.protectiveStop || s.emergencyStop) ? 'rgba(90,16,16,0.85)' : undefined);
}

// ---------------------------------------------------------------- desktop view
const controls = new OrbitControls(camera, renderer.domElement);
controls.enableDamping = false;
function resetView() {
  if (!state.hello) return;
  camera.position.copy(ros(state.hello.scene.eye_m));
  controls.target.copy(ros(state.hello.scene.look_at_m));
  controls.update();
  xrRecenterPending = true;
}
document.getElementById('recenter').addEventListener('click', () => resetView());
window.addEventListener('resize', () => {
  if (renderer.xr.isPresenting) return;
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
});

// ---------------------------------------------------------------- connection
let ws = null, pingTimer = null, pingToken = 0;
const pings = new Map();
function connect() {
  const url = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws`;
  ws = new WebSocket(url);
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => {
    state.connected = true;
    state.connects++;
    pingTimer = setInterval(() => {
      if (ws.readyState !== WebSocket.OPEN) return;
      pingToken++;
      pings.set(pingToken, performance.now());
      ws.send(P.encodePing(pingToken));
    }, 1000);
    drawStatus();
  };
  ws.onclose = () => {
    state.connected = false;
    clearInterval(pingTimer);
    drawStatus();
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    try { onFrame(ev.data); } catch (e) { state.decodeErrors++; state.errors.push(`decode: ${e.message}`); }
  };
}

function onFrame(buf) {
  const [kind, dv] = P.header(buf);
  state.frames[kind] = (state.frames[kind] || 0) + 1;
  state.bytes += buf.byteLength;
  switch (kind) {
    case P.Kind.Hello: applyHello(P.decodeJson(buf)); break;
    case P.Kind.Robot: applyRobot(P.decodeJson(buf)); break;
    case P.Kind.Arm: { const j = P.decodeJoints(buf, dv); if (robot) robot.setArm(j.positions); state.robot.armStamp = Number(j.stampNs); break; }
    case P.Kind.Hand: { const j = P.decodeJoints(buf, dv); if (robot) robot.setHand(j.positions); state.robot.handStamp = Number(j.stampNs); break; }
    case P.Kind.Mesh: applyMesh(P.decodeMesh(buf, dv)); break;
    case P.Kind.Trial: applyTrial(P.decodeTrial(buf, dv)); break;
    case P.Kind.Status: state.status = P.decodeStatus(buf, dv); drawStatus(); break;
    case P.Kind.Forces: onForces(P.decodeForces(buf, dv)); break;
    case P.Kind.ArmEvent: { const e = P.decodeArmEvent(buf, dv); state.events.push(e.detail || `event ${e.kind}`); if (state.events.length > 20) state.events.shift(); break; }
    case P.Kind.Pong: {
      const p = P.decodePong(buf, dv);
      const t0 = pings.get(Number(p.token));
      if (t0 !== undefined) { state.pingMs = performance.now() - t0; pings.delete(Number(p.token)); }
      break;
    }
    case P.Kind.Control: state.control = P.decodeControl(buf, dv); break;
    default: throw new P.FrameError(`unknown kind ${kind}`);
  }
}

// ---------------------------------------------------------------- headset
let xrRecenterPending = true;
let baseSpace = null;
const enc = new P.ControllerEncoder();
const tmp = { m: new THREE.Matrix4(), h: new THREE.Matrix4(), e: new THREE.Matrix4(), p: new THREE.Vector3(), q: new THREE.Quaternion(),
  s: new THREE.Vector3(), rootInv: new THREE.Matrix4(), rootInvQ: new THREE.Quaternion(), euler: new THREE.Euler(0, 0, 0, 'YXZ') };
let lastHaptic = 0;
let forces = null;
let recenterButtonWasDown = false;

function onForces(f) { forces = f; }

function yawOnly(pos, quat, out) {
  tmp.euler.setFromQuaternion(quat, 'YXZ');
  return out.makeRotationY(tmp.euler.y).setPosition(pos);
}

function recenter(frame) {
  // Maps the headset's current position and heading onto the configured viewpoint.
  const pose = frame.getViewerPose(baseSpace);
  if (!pose || !state.hello) return;
  const o = pose.transform.orientation, p = pose.transform.position;
  const head = yawOnly(tmp.p.set(p.x, p.y, p.z), tmp.q.set(o.x, o.y, o.z, o.w), tmp.h);
  const eye = ros(state.hello.scene.eye_m), look = ros(state.hello.scene.look_at_m);
  const dir = look.sub(eye);
  const eyeM = tmp.e.makeRotationY(Math.atan2(-dir.x, -dir.z)).setPosition(eye);
  const offset = tmp.m.multiplyMatrices(head, eyeM.invert());
  offset.decompose(tmp.p, tmp.q, tmp.s);
  const xf = new XRRigidTransform({ x: tmp.p.x, y: tmp.p.y, z: tmp.p.z }, { x: tmp.q.x, y: tmp.q.y, z: tmp.q.z, w: tmp.q.w });
  renderer.xr.setReferenceSpace(baseSpace.getOffsetReferenceSpace(xf));
  state.xr.recenters++;
}

function controllerInput(frame) {
  const session = renderer.xr.getSession();
  const space = renderer.xr.getReferenceSpace();
  let src = null;
  for (const s of session.inputSources) {
    if (!s.gamepad || !s.gripSpace) continue;
    if (!src || s.handedness === 'right') src = s;
  }
  if (!src) return;
  const b = src.gamepad.buttons;
  const recenterDown = !!((b[4] && b[4].pressed) || (b[3] && b[3].pressed));
  if (recenterDown && !recenterButtonWasDown) xrRecenterPending = true;
  recenterButtonWasDown = recenterDown;
  if (!state.hello.controller.enabled || !ws || ws.readyState !== WebSocket.OPEN) return;
  const pose = frame.getPose(src.gripSpace, space);
  const tracked = !!pose && !pose.emulatedPosition;
  if (pose) {
    const t = pose.transform;
    // three world → robot base frame (the inverse of root's transform).
    tmp.rootInv.copy(root.matrixWorld).invert();
    tmp.p.set(t.position.x, t.position.y, t.position.z).applyMatrix4(tmp.rootInv);
    tmp.rootInvQ.setFromRotationMatrix(tmp.rootInv);
    tmp.q.set(t.orientation.x, t.orientation.y, t.orientation.z, t.orientation.w).premultiply(tmp.rootInvQ);
  }
  const grip = !!(b[1] && b[1].pressed);
  const trigger = b[0] ? b[0].value : 0;
  ws.send(enc.encode(grip && tracked, tracked, trigger, tmp.p.x, tmp.p.y, tmp.p.z, tmp.q.x, tmp.q.y, tmp.q.z, tmp.q.w));
  state.xr.inputsSent++;
  // Tactile force → vibration, at most every 50 ms.
  const now = performance.now();
  if (forces && now - lastHaptic > 50 && src.gamepad.hapticActuators && src.gamepad.hapticActuators.length) {
    lastHaptic = now;
    const f = forces.stale ? 0 : Math.max(...forces.forces);
    const intensity = Math.min(1, f / state.hello.controller.vibration_full_scale_n);
    if (intensity > 0.02) src.gamepad.hapticActuators[0].pulse(intensity, 60);
  }
}

async function setupXr() {
  const button = document.getElementById('enter-vr');
  if (!navigator.xr) { button.textContent = 'WebXR not available'; return; }
  let supported = false;
  try { supported = await navigator.xr.isSessionSupported('immersive-vr'); } catch (e) { state.xr.errors.push(String(e)); }
  state.xr.supported = supported;
  if (!supported) { button.textContent = 'VR not supported'; return; }
  button.disabled = false;
  button.textContent = 'Enter VR';
  button.addEventListener('click', async () => {
    if (renderer.xr.isPresenting) { await renderer.xr.getSession().end(); return; }
    try {
      const session = await navigator.xr.requestSession('immersive-vr', { optionalFeatures: ['local-floor'] });
      session.addEventListener('end', () => {
        state.xr.active = false;
        button.textContent = 'Enter VR';
        renderer.xr.setReferenceSpace(null);
      });
      await renderer.xr.setSession(session);
      baseSpace = renderer.xr.getReferenceSpace();
      xrRecenterPending = true;
      state.xr.active = true;
      state.xr.mode = 'immersive-vr';
      button.textContent = 'Exit VR';
    } catch (e) {
      state.xr.errors.push(String(e));
      state.errors.push(`xr: ${e}`);
    }
  });
}

// ---------------------------------------------------------------- frame loop
let lastFrame = 0, fpsFrames = 0, fpsSince = 0, lastCountdown = 0;
function onAnimationFrame(time, frame) {
  const now = performance.now();
  if (lastFrame) state.render.maxFrameMs = Math.max(state.render.maxFrameMs * 0.995, now - lastFrame);
  lastFrame = now;
  fpsFrames++;
  if (now - fpsSince > 1000) { state.render.fps = (fpsFrames * 1000) / (now - fpsSince); fpsFrames = 0; fpsSince = now; }
  if (robot) { robot.pose(); state.robot.poses = robot.poses; }
  if (now - lastCountdown > 100) { lastCountdown = now; drawCountdown(); }
  if (frame) {
    state.xr.frames++;
    if (xrRecenterPending && baseSpace) { xrRecenterPending = false; recenter(frame); }
    controllerInput(frame);
  } else {
    controls.update();
  }
  renderer.render(scene, camera);
  state.render.frames++;
}

// For the browser test: where a robot-frame point lands on the screen (CSS pixels).
state.project = (p) => {
  const v = root.localToWorld(new THREE.Vector3(p[0], p[1], p[2])).project(camera);
  return { x: (v.x + 1) / 2 * window.innerWidth, y: (1 - v.y) / 2 * window.innerHeight, inFront: v.z < 1 };
};
state.xrFrameRates = () => (renderer.xr.getSession() ? renderer.xr.getSession().supportedFrameRates : null);

drawStatus();
drawCountdown();
renderer.setAnimationLoop(onAnimationFrame);
setupXr();
connect();
