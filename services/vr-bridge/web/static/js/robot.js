// The robot from the bridge's description (URDF links, joints, primitives), posed by forward
// kinematics from the live joint states: child = parent · origin · motion(axis, q). The same
// chain as RobotModel::link_poses in src/robot.rs. Matrices are preallocated; posing allocates
// nothing.
import * as THREE from 'three';

const Z_TO_Y = new THREE.Matrix4().makeRotationX(Math.PI / 2); // three's primitives are along y

function originMatrix(xyz, rpy) {
  // URDF rpy: R = Rz(yaw) · Ry(pitch) · Rx(roll).
  const e = new THREE.Euler(rpy[0], rpy[1], rpy[2], 'ZYX');
  const m = new THREE.Matrix4().makeRotationFromEuler(e);
  m.setPosition(xyz[0], xyz[1], xyz[2]);
  return m;
}

export class Robot {
  constructor(description, opacity) {
    this.group = new THREE.Group();
    this.group.name = 'robot';
    this.desc = description;
    this.material = new THREE.MeshStandardMaterial({
      color: 0x9fb4c8, metalness: 0.1, roughness: 0.6, transparent: true, opacity, depthWrite: false,
    });
    this.links = description.links.map((name) => {
      const g = new THREE.Group();
      g.name = name;
      g.matrixAutoUpdate = false;
      this.group.add(g);
      return g;
    });
    this.world = this.links.map(() => new THREE.Matrix4());
    this.joints = description.joints.map((j) => ({
      ...j,
      originM: originMatrix(j.xyz, j.rpy),
      axisV: new THREE.Vector3(j.axis[0], j.axis[1], j.axis[2]).normalize(),
    }));
    this.values = new Float64Array(this.joints.length);
    this.motion = new THREE.Matrix4();
    this.shapeCount = 0;
    for (const s of description.shapes) {
      const geom = this.geometry(s);
      if (!geom) continue;
      const mesh = new THREE.Mesh(geom, this.material);
      mesh.matrixAutoUpdate = false;
      mesh.matrix.copy(originMatrix(s.xyz, s.rpy));
      if (s.type === 'cylinder' || s.type === 'capsule') mesh.matrix.multiply(Z_TO_Y);
      mesh.renderOrder = 2;
      this.links[s.link].add(mesh);
      this.shapeCount++;
    }
    this.arm = new Float32Array(16);
    this.hand = new Float32Array(16);
    this.dirty = true;
    this.poses = 0;
  }

  geometry(s) {
    switch (s.type) {
      case 'box': return new THREE.BoxGeometry(s.size[0], s.size[1], s.size[2]);
      case 'cylinder': return new THREE.CylinderGeometry(s.radius, s.radius, s.length, 20);
      case 'capsule': return new THREE.CapsuleGeometry(s.radius, s.length, 6, 16);
      case 'sphere': return new THREE.SphereGeometry(s.radius, 16, 12);
      default: return null;
    }
  }

  setArm(positions) { this.arm.set(positions.subarray(0, Math.min(16, positions.length))); this.dirty = true; }
  setHand(positions) { this.hand.set(positions.subarray(0, Math.min(16, positions.length))); this.dirty = true; }

  // Forward kinematics, only when a joint state changed.
  pose() {
    if (!this.dirty) return;
    this.dirty = false;
    this.poses++;
    const w = this.world;
    w[this.desc.root].identity();
    for (let k = 0; k < this.joints.length; k++) {
      const j = this.joints[k];
      let q = 0;
      if (j.source) q = (j.source[0] === 'arm' ? this.arm : this.hand)[j.source[1]] || 0;
      if (j.mimic) q = j.mimic[1] * this.values[j.mimic[0]] + j.mimic[2];
      this.values[k] = q;
      w[j.child].multiplyMatrices(w[j.parent], j.originM);
      if (j.kind === 'revolute') w[j.child].multiply(this.motion.makeRotationAxis(j.axisV, q));
      else if (j.kind === 'prismatic') w[j.child].multiply(this.motion.makeTranslation(j.axisV.x * q, j.axisV.y * q, j.axisV.z * q));
    }
    for (let i = 0; i < this.links.length; i++) {
      this.links[i].matrix.copy(w[i]);
      this.links[i].matrixWorldNeedsUpdate = true;
    }
  }
}
