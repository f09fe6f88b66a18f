// Text panels drawn into canvases and shown as textured planes in the scene, so they are seen
// in the headset as on the desktop. A panel redraws only when its text changes.
import * as THREE from 'three';

export class Panel {
  constructor(name, widthM, heightM, px = 512) {
    this.canvas = document.createElement('canvas');
    this.canvas.width = px;
    this.canvas.height = Math.round(px * heightM / widthM);
    this.ctx = this.canvas.getContext('2d');
    this.texture = new THREE.CanvasTexture(this.canvas);
    this.texture.colorSpace = THREE.SRGBColorSpace;
    this.mesh = new THREE.Mesh(
      new THREE.PlaneGeometry(widthM, heightM),
      new THREE.MeshBasicMaterial({ map: this.texture, transparent: true, depthTest: false }),
    );
    this.mesh.name = name;
    this.mesh.renderOrder = 10;
    this.key = null;
    this.redraws = 0;
  }

  // lines: [[text, cssColor, sizeFraction], ...]; redraws only if they differ from the last.
  draw(lines, background = 'rgba(20,24,30,0.78)') {
    const key = lines.map((l) => l.join('|')).join('\n') + background;
    if (key === this.key) return false;
    this.key = key;
    const { ctx, canvas } = this;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = background;
    const r = canvas.height * 0.08;
    ctx.beginPath();
    ctx.roundRect(0, 0, canvas.width, canvas.height, r);
    ctx.fill();
    let y = canvas.height * 0.06;
    for (const [text, color, size] of lines) {
      const h = canvas.height * size;
      ctx.font = `600 ${Math.round(h * 0.8)}px system-ui, sans-serif`;
      ctx.fillStyle = color;
      ctx.textBaseline = 'top';
      ctx.fillText(text, canvas.width * 0.05, y, canvas.width * 0.9);
      y += h;
    }
    this.texture.needsUpdate = true;
    this.redraws++;
    return true;
  }
}

// [00'20"] as in the paper's scene.
export function formatCountdown(s) {
  const t = Math.max(0, Math.ceil(s));
  const m = Math.floor(t / 60), sec = t % 60;
  return `[${String(m).padStart(2, '0')}'${String(sec).padStart(2, '0')}"]`;
}
