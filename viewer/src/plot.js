// A small line plot (SVG) of alpha over time with a cursor at the current sample.

const NS = "http://www.w3.org/2000/svg";

function el(name, attrs, parent) {
  const node = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  parent.appendChild(node);
  return node;
}

const W = 300;
const H = 150;
const PAD = { l: 34, r: 8, t: 8, b: 22 };

/** Draw alpha [rad] over t [s] into ``svg``; ``cursor`` is a sample index or null. */
export function drawAlphaPlot(svg, t, alpha, cursor) {
  svg.replaceChildren();
  el("rect", { x: PAD.l, y: PAD.t, width: W - PAD.l - PAD.r, height: H - PAD.t - PAD.b, class: "plot-frame" }, svg);
  if (!t || t.length < 2) {
    el("text", { x: W / 2, y: H / 2, class: "tick", "text-anchor": "middle" }, svg).textContent = "no trajectory yet";
    return;
  }
  const deg = alpha.map((a) => (a === null ? null : (a * 180) / Math.PI));
  const finite = deg.filter((a) => a !== null);
  let lo = Math.min(...finite, 0);
  let hi = Math.max(...finite, 0);
  if (hi - lo < 10) {
    lo -= 5;
    hi += 5;
  }
  const t1 = t[t.length - 1] || 1;
  const x = (v) => PAD.l + ((W - PAD.l - PAD.r) * v) / t1;
  const y = (v) => H - PAD.b - ((H - PAD.t - PAD.b) * (v - lo)) / (hi - lo);
  let d = "";
  let pen = false;
  deg.forEach((a, i) => {
    if (a === null) {
      pen = false;
      return;
    }
    d += `${pen ? "L" : "M"}${x(t[i]).toFixed(1)} ${y(a).toFixed(1)} `;
    pen = true;
  });
  el("path", { d, class: "plot-line" }, svg);
  for (const v of [lo, hi]) {
    el("text", { x: PAD.l - 4, y: y(v), class: "tick", "text-anchor": "end", "dominant-baseline": "middle" }, svg).textContent =
      `${v.toFixed(0)}°`;
  }
  el("text", { x: W - PAD.r, y: H - 6, class: "tick", "text-anchor": "end" }, svg).textContent = `${t1.toFixed(2)} s`;
  el("text", { x: PAD.l, y: H - 6, class: "tick" }, svg).textContent = "0";
  if (cursor !== null && cursor !== undefined && t[cursor] !== undefined) {
    el("line", { x1: x(t[cursor]), x2: x(t[cursor]), y1: PAD.t, y2: H - PAD.b, class: "plot-cursor" }, svg);
  }
}
