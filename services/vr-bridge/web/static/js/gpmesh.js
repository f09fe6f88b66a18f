// The GP mesh: vertex positions, normals and variance colours in GPU buffers that are reused
// while a new mesh fits, and reallocated (with headroom) only when it does not. Nothing here
// runs per frame: only when a mesh message arrives.
import * as THREE from 'three';

const LOW = new THREE.Color(0x1f5cff); // low variance: blue
const HIGH = new THREE.Color(0xff2a1a); // high variance: red

// Colour of a normalised variance (k(0) = 1: 0 at a contact, 1 far from every contact).
export function varianceColor(v, out) {
  const t = Math.min(1, Math.max(0, v));
  out[0] = LOW.r + (HIGH.r - LOW.r) * t;
  out[1] = LOW.g + (HIGH.g - LOW.g) * t;
  out[2] = LOW.b + (HIGH.b - LOW.b) * t;
  return out;
}

export class GpMesh {
  constructor() {
    this.material = new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.7, metalness: 0.0, side: THREE.DoubleSide });
    this.mesh = new THREE.Mesh(new THREE.BufferGeometry(), this.material);
    this.mesh.name = 'gp-mesh';
    this.mesh.visible = false;
    this.mesh.frustumCulled = false;
    this.capVertices = 0;
    this.capIndices = 0;
    this.rebuilds = 0;
    this.uploads = 0;
    this.revision = -1;
    this.vertexCount = 0;
    this.triangleCount = 0;
    this.isPrior = true;
    this.varianceMin = NaN;
    this.varianceMax = NaN;
    this.rgb = [0, 0, 0];
  }

  allocate(nv, ni) {
    // 1.5× headroom: a growing GP mesh reallocates a few times, not on every update.
    const capV = Math.max(1024, Math.ceil(nv * 1.5));
    const capI = Math.max(3072, Math.ceil(ni * 1.5 / 3) * 3);
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(capV * 3), 3).setUsage(THREE.DynamicDrawUsage));
    g.setAttribute('normal', new THREE.BufferAttribute(new Float32Array(capV * 3), 3).setUsage(THREE.DynamicDrawUsage));
    g.setAttribute('color', new THREE.BufferAttribute(new Float32Array(capV * 3), 3).setUsage(THREE.DynamicDrawUsage));
    g.setIndex(new THREE.BufferAttribute(new Uint32Array(capI), 1).setUsage(THREE.DynamicDrawUsage));
    this.mesh.geometry.dispose();
    this.mesh.geometry = g;
    this.capVertices = capV;
    this.capIndices = capI;
    this.rebuilds++;
  }

  update(m) {
    const nv = m.vertexCount, ni = m.indexCount;
    if (nv > this.capVertices || ni > this.capIndices) this.allocate(nv, ni);
    const g = this.mesh.geometry;
    const pos = g.attributes.position, nor = g.attributes.normal, col = g.attributes.color, idx = g.index;
    pos.array.set(m.vertices);
    idx.array.set(m.indices);
    if (m.normals) nor.array.set(m.normals);
    else this.computeNormals(pos.array, idx.array, nor.array, nv, ni);
    let lo = Infinity, hi = -Infinity;
    const c = col.array, rgb = this.rgb;
    for (let i = 0; i < nv; i++) {
      const v = m.variance ? m.variance[i] : 1;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
      varianceColor(v, rgb);
      c[3 * i] = rgb[0]; c[3 * i + 1] = rgb[1]; c[3 * i + 2] = rgb[2];
    }
    for (const [a, n] of [[pos, nv * 3], [nor, nv * 3], [col, nv * 3], [idx, ni]]) {
      a.clearUpdateRanges();
      a.addUpdateRange(0, n);
      a.needsUpdate = true;
    }
    g.setDrawRange(0, ni);
    this.uploads++;
    this.revision = Number(m.revision);
    this.vertexCount = nv;
    this.triangleCount = ni / 3;
    this.isPrior = m.isPrior;
    this.varianceMin = nv ? lo : NaN;
    this.varianceMax = nv ? hi : NaN;
  }

  computeNormals(p, idx, n, nv, ni) {
    n.fill(0, 0, nv * 3);
    for (let t = 0; t < ni; t += 3) {
      const a = 3 * idx[t], b = 3 * idx[t + 1], c = 3 * idx[t + 2];
      const ux = p[b] - p[a], uy = p[b + 1] - p[a + 1], uz = p[b + 2] - p[a + 2];
      const vx = p[c] - p[a], vy = p[c + 1] - p[a + 1], vz = p[c + 2] - p[a + 2];
      const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      for (const k of [a, b, c]) { n[k] += nx; n[k + 1] += ny; n[k + 2] += nz; }
    }
    for (let i = 0; i < nv * 3; i += 3) {
      const l = Math.hypot(n[i], n[i + 1], n[i + 2]) || 1;
      n[i] /= l; n[i + 1] /= l; n[i + 2] /= l;
    }
  }
}
