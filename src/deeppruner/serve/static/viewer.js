// A small point-cloud viewer on a 2D canvas (no WebGL needed): perspective projection,
// a depth buffer, drag to orbit, wheel to zoom.  Written for deeppruner serve.
"use strict";

class PointViewer {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.xyz = new Float32Array(0);
    this.rgb = new Uint8Array(0);
    this.reset();
    let drag = null;
    canvas.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("pointermove", (e) => {
      if (!drag) return;
      this.yaw += (e.clientX - drag[0]) * 0.01;
      this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + (e.clientY - drag[1]) * 0.01));
      drag = [e.clientX, e.clientY];
      this.draw();
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.zoom *= Math.exp(-e.deltaY * 0.001);
      this.draw();
    }, { passive: false });
    canvas.addEventListener("dblclick", () => { this.reset(); this.draw(); });
  }

  reset() { this.yaw = 0.45; this.pitch = 0.25; this.zoom = 1.7; }

  // xyz: Float32Array of x,y,z (camera frame: x right, y down, z forward); rgb: Uint8Array.
  setPoints(xyz, rgb) {
    this.xyz = xyz;
    this.rgb = rgb;
    const n = xyz.length / 3;
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < n; i++) {
      for (let k = 0; k < 3; k++) {
        const v = xyz[3 * i + k];
        if (v < lo[k]) lo[k] = v;
        if (v > hi[k]) hi[k] = v;
      }
    }
    this.center = n ? lo.map((l, k) => (l + hi[k]) / 2) : [0, 0, 0];
    this.radius = n ? Math.max(1e-6, ...lo.map((l, k) => (hi[k] - l) / 2)) : 1;
    this.reset();
    this.draw();
  }

  draw() {
    const { canvas, ctx } = this;
    const w = canvas.width, h = canvas.height;
    const img = ctx.createImageData(w, h);
    const px = img.data;
    for (let i = 0; i < px.length; i += 4) { px[i] = 17; px[i + 1] = 17; px[i + 2] = 22; px[i + 3] = 255; }
    const zbuf = new Float32Array(w * h).fill(Infinity);
    const cy = Math.cos(this.yaw), sy = Math.sin(this.yaw), cp = Math.cos(this.pitch), sp = Math.sin(this.pitch);
    const [mx, my, mz] = this.center, r = this.radius;
    const dist = 3.0, f = 0.9 * Math.min(w, h) * this.zoom;
    const n = this.xyz.length / 3;
    for (let i = 0; i < n; i++) {
      // Centre and scale to a unit box; flip y so up is up.
      const x = (this.xyz[3 * i] - mx) / r, y = -(this.xyz[3 * i + 1] - my) / r, z = (this.xyz[3 * i + 2] - mz) / r;
      const x1 = cy * x + sy * z, z1 = -sy * x + cy * z;     // yaw about y
      const y2 = cp * y - sp * z1, z2 = sp * y + cp * z1;    // pitch about x
      const depth = z2 + dist;
      if (depth <= 0.05) continue;
      const u = Math.round(w / 2 + f * x1 / depth), v = Math.round(h / 2 - f * y2 / depth);
      for (let dv = 0; dv < 2; dv++) {
        for (let du = 0; du < 2; du++) {
          const uu = u + du, vv = v + dv;
          if (uu < 0 || vv < 0 || uu >= w || vv >= h) continue;
          const o = vv * w + uu;
          if (depth >= zbuf[o]) continue;
          zbuf[o] = depth;
          px[4 * o] = this.rgb[3 * i]; px[4 * o + 1] = this.rgb[3 * i + 1]; px[4 * o + 2] = this.rgb[3 * i + 2];
        }
      }
    }
    ctx.putImageData(img, 0, 0);
  }
}
window.PointViewer = PointViewer;
