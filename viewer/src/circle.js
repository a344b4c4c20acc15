// The redundancy circle (SVG): forbidden alpha sectors coloured by their source (joint
// limit vs obstacle), the feasible arcs, each branch's own feasible arcs, the chosen alpha.
// alpha = 0 (elbow down) is at the bottom, +90 deg to the right.

const NS = "http://www.w3.org/2000/svg";
const TAU = 2 * Math.PI;
const deg = (a) => `${((a * 180) / Math.PI).toFixed(1)}°`;

/** "joint" (limits, wrist bend) or "obstacle" for a sector source. */
export function sourceKind(source) {
  return source.startsWith("obstacle:") ? "obstacle" : "joint";
}

function point(alpha, r) {
  return [r * Math.sin(alpha), r * Math.cos(alpha)];
}

/** SVG path data of the arc [lo, hi] (radians, lo < hi) at radius r. */
export function arcPath(lo, hi, r) {
  if (hi - lo >= TAU - 1e-9) {
    const [x0, y0] = point(lo, r);
    const [x1, y1] = point(lo + Math.PI, r);
    return `M ${x0} ${y0} A ${r} ${r} 0 1 0 ${x1} ${y1} A ${r} ${r} 0 1 0 ${x0} ${y0}`;
  }
  const [x0, y0] = point(lo, r);
  const [x1, y1] = point(hi, r);
  const large = hi - lo > Math.PI ? 1 : 0;
  return `M ${x0.toFixed(3)} ${y0.toFixed(3)} A ${r} ${r} 0 ${large} 0 ${x1.toFixed(3)} ${y1.toFixed(3)}`;
}

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

function arc(parent, lo, hi, r, cls, title, extra = {}) {
  const path = el("path", { d: arcPath(lo, hi, r), class: cls, ...extra }, parent);
  el("title", {}, path).textContent = title;
  return path;
}

/**
 * Draw ``result`` (one /v1/ik result) into ``svg`` and list its sectors in ``list``.
 * ``selected``: index of the shown solution; ``onHover``: called with a text or null.
 */
export function drawCircle(svg, list, result, selected, onHover) {
  svg.replaceChildren();
  list.replaceChildren();
  el("circle", { r: 90, class: "track" }, svg);
  for (const [a, label] of [
    [0, "0"],
    [Math.PI / 2, "90"],
    [Math.PI, "180"],
    [-Math.PI / 2, "-90"],
  ]) {
    const [x, y] = point(a, 104);
    el("text", { x, y, class: "tick", "text-anchor": "middle", "dominant-baseline": "middle" }, svg).textContent = label;
  }
  if (!result) return;
  const hover = (text) => () => onHover && onHover(text);
  for (const [lo, hi] of result.alpha_feasible || []) {
    const t = `feasible: ${deg(lo)} … ${deg(hi)}`;
    const p = arc(svg, lo, hi, 76, "arc feasible", t);
    p.addEventListener("mouseenter", hover(t));
    p.addEventListener("mouseleave", hover(null));
  }
  (result.solutions || []).forEach((s, k) => {
    const r = 62 - 7 * k;
    if (r < 20) return;
    const cls = k === selected ? "arc branch selected" : "arc branch";
    for (const [lo, hi] of s.alpha_feasible || []) {
      arc(svg, lo, hi, r, cls, `branch ${branchLabel(s)}: ${deg(lo)} … ${deg(hi)}`);
    }
  });
  for (const sector of result.alpha_forbidden || []) {
    const [lo, hi] = sector.interval;
    const kind = sourceKind(sector.source);
    const t = `${sector.source}: ${deg(lo)} … ${deg(hi)}`;
    const p = arc(svg, lo, hi, 90, `arc sector ${kind}`, t, { "data-source": sector.source });
    p.addEventListener("mouseenter", hover(t));
    p.addEventListener("mouseleave", hover(null));
    const li = document.createElement("li");
    li.className = kind;
    li.dataset.source = sector.source;
    li.textContent = t;
    list.appendChild(li);
  }
  const shown = (result.solutions || [])[selected];
  if (shown && shown.alpha !== null && shown.alpha !== undefined) {
    const [x, y] = point(shown.alpha, 96);
    el("line", { x1: 0, y1: 0, x2: x, y2: y, class: "alpha-hand" }, svg);
    el("circle", { cx: x, cy: y, r: 4, class: "alpha-dot" }, svg);
  }
}

/** "+ - +" style label of a solution's branch signs (shoulder, elbow, wrist). */
export function branchLabel(solution) {
  const b = solution.branch;
  if (!b) return "numerical";
  const s = (v) => (v > 0 ? "+" : "−");
  return `${s(b.shoulder)}${s(b.elbow)}${s(b.wrist)}`;
}

/** Mark ``alpha`` (a trajectory sample's, or null to clear) on the circle drawn in ``svg``. */
export function markAlpha(svg, alpha) {
  let dot = svg.querySelector(".traj-dot");
  if (alpha === null || alpha === undefined) {
    if (dot) dot.remove();
    return;
  }
  if (!dot) {
    dot = el("circle", { r: 5, class: "traj-dot" }, svg);
    el("title", {}, dot).textContent = "alpha of the trajectory sample";
  }
  const [x, y] = point(alpha, 90);
  dot.setAttribute("cx", x.toFixed(2));
  dot.setAttribute("cy", y.toFixed(2));
}
