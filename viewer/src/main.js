// The mrobot viewer: interactive IK with the redundancy circle, obstacles, trajectories and
// jobs, all through the service's own API (same origin; a bearer token when one is set).
import * as THREE from "three";
import { api, apiText, getToken, setToken } from "./api.js";
import { branchLabel, drawCircle, markAlpha } from "./circle.js";
import { drawAlphaPlot } from "./plot.js";
import { RobotScene } from "./scene.js";
import "./style.css";

const $ = (id) => document.getElementById(id);
const D2R = Math.PI / 180;
const R2D = 180 / Math.PI;
const MAX_TRAJ_FRAMES = 400;
const JOB_POLL_MS = 1500;

/** Scenario defaults of core.experiments: the start tool point, hand along +x. */
const START_POSITION = [0.55, 0.25, 0.2];
const HAND_X_RPY = [0, 0, -90];

const state = {
  robotName: "mrobot9",
  robot: null,
  target: { position: [0.62, 0.1, 0.38], rpy: [...HAND_X_RPY] },
  trunk: { fixed: false, value: 0 },
  shoulder: { fixed: false, value: 0 },
  alphaMode: "max_margin",
  alphaValue: 0,
  obstacles: [],
  nextObstacle: 1,
  result: null,
  frames: [],
  selected: 0,
  shownJoints: null,
  start: null,
  traj: null,
  playing: false,
  mode: "ik",
};

const view = new RobotScene($("view"));

function setStatus(text, kind = "info") {
  const node = $("status");
  node.textContent = text;
  node.className = kind;
}

function quaternionOf(rpyDeg) {
  const [r, p, y] = rpyDeg.map((v) => v * D2R);
  return new THREE.Quaternion().setFromEuler(new THREE.Euler(r, p, y, "ZYX"));
}

function targetWire() {
  const q = quaternionOf(state.target.rpy);
  return { position: [...state.target.position], orientation: [q.x, q.y, q.z, q.w] };
}

function obstaclesWire() {
  return state.obstacles.map((o) => ({ type: "sphere", id: o.id, center: [...o.center], radius: o.radius }));
}

// ---- panel: target, redundancy -------------------------------------------------------

const TARGET_FIELDS = [
  { key: "x", label: "x [m]", min: -1, max: 1, step: 0.005, get: () => state.target.position[0], set: (v) => (state.target.position[0] = v) },
  { key: "y", label: "y [m]", min: -1, max: 1, step: 0.005, get: () => state.target.position[1], set: (v) => (state.target.position[1] = v) },
  { key: "z", label: "z [m]", min: -0.4, max: 1.2, step: 0.005, get: () => state.target.position[2], set: (v) => (state.target.position[2] = v) },
  { key: "roll", label: "roll [°]", min: -180, max: 180, step: 1, get: () => state.target.rpy[0], set: (v) => (state.target.rpy[0] = v) },
  { key: "pitch", label: "pitch [°]", min: -90, max: 90, step: 1, get: () => state.target.rpy[1], set: (v) => (state.target.rpy[1] = v) },
  { key: "yaw", label: "yaw [°]", min: -180, max: 180, step: 1, get: () => state.target.rpy[2], set: (v) => (state.target.rpy[2] = v) },
];

function sliderRow(parent, { id, label, min, max, step, value, onInput }) {
  const row = document.createElement("div");
  row.className = "slider";
  row.innerHTML = `<span class="name">${label}</span>`;
  const range = Object.assign(document.createElement("input"), { type: "range", id, min, max, step, value });
  const num = Object.assign(document.createElement("input"), { type: "number", id: `${id}-num`, min, max, step, value });
  range.addEventListener("input", () => {
    num.value = range.value;
    onInput(Number(range.value));
  });
  num.addEventListener("change", () => {
    if (num.value === "" || !Number.isFinite(Number(num.value))) return;
    range.value = num.value;
    onInput(Number(num.value));
  });
  row.append(range, num);
  parent.appendChild(row);
  return { range, num, set: (v) => ((range.value = v), (num.value = Number(v).toFixed(step < 1 ? 3 : 0))) };
}

const targetInputs = {};
for (const f of TARGET_FIELDS) {
  targetInputs[f.key] = sliderRow($("target-fields"), {
    id: `target-${f.key}`,
    label: f.label,
    min: f.min,
    max: f.max,
    step: f.step,
    value: f.get(),
    onInput: (v) => {
      f.set(v);
      targetChanged();
    },
  });
}

function syncTargetFields() {
  for (const f of TARGET_FIELDS) targetInputs[f.key].set(f.get());
}

const bodyInputs = {};
function buildRedundancyFields() {
  const parent = $("redundancy-fields");
  parent.replaceChildren();
  for (const name of ["trunk", "shoulder"]) {
    const j = state.robot.joints.findIndex((joint) => joint.name === name);
    if (j < 0) continue;
    const [lo, hi] = state.robot.joints[j].limits.map((v) => v * R2D);
    const wrap = document.createElement("div");
    wrap.className = "body-dof";
    const fix = Object.assign(document.createElement("input"), { type: "checkbox", id: `${name}-fix`, checked: state[name].fixed });
    const lab = document.createElement("label");
    lab.append(fix, ` fix ${name} (else the service chooses)`);
    wrap.appendChild(lab);
    parent.appendChild(wrap);
    const value = Math.min(Math.max(state[name].value * R2D, lo), hi);
    const input = sliderRow(wrap, {
      id: name,
      label: `${name} [°]`,
      min: lo.toFixed(1),
      max: hi.toFixed(1),
      step: 0.5,
      value,
      onInput: (v) => {
        state[name].value = v * D2R;
        state[name].fixed = true;
        fix.checked = true;
        solveSoon();
      },
    });
    fix.addEventListener("change", () => {
      state[name].fixed = fix.checked;
      solveSoon();
    });
    bodyInputs[name] = input;
  }
}

$("alpha-mode").addEventListener("change", (e) => {
  state.alphaMode = e.target.value;
  solveSoon();
});
$("alpha").addEventListener("input", (e) => {
  state.alphaValue = Number(e.target.value) * D2R;
  $("alpha-out").textContent = `${e.target.value}°`;
  if (state.alphaMode === "max_margin" || state.alphaMode === "nearest") {
    state.alphaMode = "fixed";
    $("alpha-mode").value = "fixed";
  }
  solveSoon();
});

// ---- IK and FK -----------------------------------------------------------------------

let inFlight = false;
let again = false;

function solveSoon() {
  if (state.mode !== "ik") leaveTrajectory();
  if (inFlight) {
    again = true;
    return;
  }
  inFlight = true;
  solve()
    .catch((err) => setStatus(`IK: ${err.message}`, "error"))
    .finally(() => {
      inFlight = false;
      if (again) {
        again = false;
        solveSoon();
      }
    });
}

function ikRequest(target = targetWire()) {
  const body = { robot: state.robotName, targets: [target], branches: "all", obstacles: obstaclesWire() };
  for (const name of ["trunk", "shoulder"]) {
    if (bodyInputs[name] && state[name].fixed) body[name] = state[name].value;
  }
  if (state.alphaMode === "fixed") body.alpha = state.alphaValue;
  else if (state.alphaMode === "preferred") {
    body.alpha_policy = "preferred";
    body.preferred_alpha = state.alphaValue;
  } else if (state.alphaMode === "nearest" && state.shownJoints) {
    body.alpha_policy = "nearest";
    body.seed = state.shownJoints;
  }
  return body;
}

async function fkLinks(joints) {
  const out = await api("/v1/fk", { method: "POST", body: { robot: state.robotName, joints, links: true } });
  return out.links;
}

async function solve() {
  const ik = await api("/v1/ik", { method: "POST", body: ikRequest() });
  const result = ik.results[0];
  const solutions = result.solutions;
  const frames = solutions.length ? await fkLinks(solutions.map((s) => s.joints)) : [];
  state.result = result;
  state.frames = frames;
  if (state.selected >= solutions.length) state.selected = 0;
  for (const name of ["trunk", "shoulder"]) {
    if (bodyInputs[name] && !state[name].fixed && result[name] !== null && result[name] !== undefined) {
      state[name].value = result[name];
      bodyInputs[name].set(result[name] * R2D);
    }
  }
  if (solutions.length) {
    const s = solutions[state.selected];
    if (state.alphaMode !== "fixed" && s.alpha !== null) {
      $("alpha").value = (s.alpha * R2D).toFixed(0);
      $("alpha-out").textContent = `${(s.alpha * R2D).toFixed(0)}°`;
    }
    setStatus(`${result.status}: ${solutions.length} branch${solutions.length > 1 ? "es" : ""}`, "ok");
  } else {
    setStatus(`${result.status}: ${result.message}`, "warn");
  }
  renderSolution();
}

function renderSolution() {
  const result = state.result;
  const solutions = result ? result.solutions : [];
  if (solutions.length) {
    view.showArm(state.frames[state.selected], { ok: true });
    const shown = state.frames[state.selected];
    view.showGhosts(state.frames.map((f, i) => (i === state.selected || samePlacement(f, shown) ? null : f)));
    showJoints(solutions[state.selected].joints);
  } else {
    view.showGhosts([]);
    if (state.shownJoints) view.armMaterial.color.set(0xb0b4ba);
    view.render();
  }
  drawCircle($("circle"), $("sectors"), result, state.selected, (text) => {
    $("circle").dataset.hover = text || "";
  });
  renderBranches();
}

/** Two sets of link frames put every link at the same place (within 1 mm): branches at
 * one alpha share the shoulder, elbow and wrist points and differ only in the rolls. */
function samePlacement(a, b) {
  return a.every((f, i) => f.position.every((v, k) => Math.abs(v - b[i].position[k]) < 1e-3));
}

function renderBranches() {
  const list = $("branches");
  list.replaceChildren();
  const result = state.result;
  if (!result) return;
  result.solutions.forEach((s, i) => {
    const b = document.createElement("button");
    b.type = "button";
    b.className = i === state.selected ? "branch selected" : "branch";
    b.dataset.index = String(i);
    const alpha = s.alpha === null ? "–" : `${(s.alpha * R2D).toFixed(1)}°`;
    b.textContent = `branch ${branchLabel(s)}  α ${alpha}  err ${s.position_error.toExponential(0)} m`;
    b.title = "show this branch (the others are drawn translucent)";
    b.addEventListener("click", () => {
      state.selected = i;
      renderSolution();
    });
    list.appendChild(b);
  });
}

function showJoints(joints) {
  state.shownJoints = joints;
  const table = $("joint-readout");
  table.replaceChildren();
  state.robot.joints.forEach((joint, i) => {
    const tr = document.createElement("tr");
    const v = joints[i];
    const [lo, hi] = joint.limits;
    const margin = Math.min(v - lo, hi - v);
    tr.innerHTML = `<th>${joint.name}</th><td class="num">${(v * R2D).toFixed(2)}°</td><td class="num">${v.toFixed(4)}</td>`;
    if (margin < 5 * D2R) tr.className = "near-limit";
    table.appendChild(tr);
  });
}

function targetChanged({ fromGizmo = false } = {}) {
  if (!fromGizmo) view.setTargetPose(state.target.position, quaternionOf(state.target.rpy));
  solveSoon();
}

// ---- dragging -------------------------------------------------------------------------

view.onDrag = (object) => {
  if (object === view.target) {
    state.target.position = object.position.toArray().map((v) => Number(v.toFixed(4)));
    const e = new THREE.Euler().setFromQuaternion(object.quaternion, "ZYX");
    state.target.rpy = [e.x, e.y, e.z].map((v) => Number((v * R2D).toFixed(2)));
    syncTargetFields();
    targetChanged({ fromGizmo: true });
  } else if (object.userData.obstacleId) {
    const o = state.obstacles.find((ob) => ob.id === object.userData.obstacleId);
    if (o) {
      o.center = object.position.toArray().map((v) => Number(v.toFixed(4)));
      renderObstacleList();
      solveSoon();
    }
  }
};

$("gizmo-rotate").addEventListener("click", () => {
  view.attachGizmo(view.target);
  const rotate = view.gizmo.mode !== "rotate";
  view.gizmo.setMode(rotate ? "rotate" : "translate");
  $("gizmo-rotate").textContent = rotate ? "translate gizmo" : "rotate gizmo";
});

$("target-from-tool").addEventListener("click", () => {
  if (!state.frames.length) return;
  const tool = state.frames[state.selected].at(-1);
  state.target.position = tool.position.map((v) => Number(v.toFixed(4)));
  const q = new THREE.Quaternion(...tool.orientation);
  const e = new THREE.Euler().setFromQuaternion(q, "ZYX");
  state.target.rpy = [e.x, e.y, e.z].map((v) => Number((v * R2D).toFixed(2)));
  syncTargetFields();
  targetChanged();
});

// ---- obstacles ------------------------------------------------------------------------

function renderObstacleList() {
  const list = $("obstacles");
  list.replaceChildren();
  for (const o of state.obstacles) {
    const row = document.createElement("div");
    row.className = "obstacle-row";
    row.dataset.id = o.id;
    const name = document.createElement("span");
    name.className = "name";
    name.textContent = o.id;
    row.appendChild(name);
    ["x", "y", "z", "r"].forEach((key, k) => {
      const input = Object.assign(document.createElement("input"), {
        type: "number",
        step: key === "r" ? 0.005 : 0.01,
        min: key === "r" ? 0.005 : -2,
        value: key === "r" ? o.radius : o.center[k],
        title: `${key} [m]`,
      });
      input.addEventListener("change", () => {
        const v = Number(input.value);
        if (!Number.isFinite(v) || (key === "r" && v <= 0)) return;
        if (key === "r") o.radius = v;
        else o.center[k] = v;
        view.setObstacles(state.obstacles);
        solveSoon();
      });
      row.appendChild(input);
    });
    const drag = Object.assign(document.createElement("button"), { type: "button", textContent: "drag", title: "attach the gizmo" });
    drag.addEventListener("click", () => {
      const mesh = view.obstacleGroup.children.find((m) => m.userData.obstacleId === o.id);
      if (mesh) view.attachGizmo(mesh);
    });
    const del = Object.assign(document.createElement("button"), { type: "button", textContent: "×", title: "remove" });
    del.className = "remove";
    del.addEventListener("click", () => {
      state.obstacles = state.obstacles.filter((ob) => ob !== o);
      view.setObstacles(state.obstacles);
      renderObstacleList();
      solveSoon();
    });
    row.append(drag, del);
    list.appendChild(row);
  }
}

$("add-obstacle").addEventListener("click", () => {
  // at the elbow of the shown solution (link frame of the elbow joint), so that it forbids
  // the alpha sector around the current one; else halfway between shoulder and target
  let center = state.target.position.map((v) => v * 0.6);
  const elbow = state.robot.joints.findIndex((j) => j.name === "elbow");
  const frames = state.frames[state.selected];
  if (frames && elbow >= 0) center = frames[elbow].position.map((v) => Number(v.toFixed(3)));
  const o = { id: `o${state.nextObstacle++}`, center, radius: 0.06 };
  state.obstacles.push(o);
  view.setObstacles(state.obstacles);
  renderObstacleList();
  solveSoon();
});

// ---- trajectories ---------------------------------------------------------------------

$("set-start").addEventListener("click", () => {
  if (state.shownJoints) {
    state.start = [...state.shownJoints];
    $("traj-status").textContent = "start set to the shown configuration";
  }
});

async function defaultStart() {
  const q = quaternionOf(HAND_X_RPY);
  const body = ikRequest({ position: START_POSITION, orientation: [q.x, q.y, q.z, q.w] });
  delete body.seed;
  delete body.alpha_policy;
  delete body.preferred_alpha;
  body.alpha = 0;
  body.trunk = 0;
  body.shoulder = 0;
  body.obstacles = [];
  const dof = state.robot.joints.length;
  if (!state.robot.joints.some((j) => j.name === "trunk")) {
    delete body.trunk;
    delete body.shoulder;
  }
  const ik = await api("/v1/ik", { method: "POST", body });
  const s = ik.results[0].solutions[0];
  return s && s.joints.length === dof ? s.joints : null;
}

$("traj-generate").addEventListener("click", async () => {
  const button = $("traj-generate");
  button.disabled = true;
  stopPlayback();
  $("traj-status").textContent = "simulating…";
  try {
    const start = state.start || (await defaultStart()) || state.shownJoints;
    state.start = start;
    const dt = Number($("traj-dt").value) || 0.01;
    const maxDuration = Number($("traj-tmax").value) || 8;
    const traj = await api("/v1/trajectories", {
      method: "POST",
      body: {
        robot: state.robotName,
        start,
        target: targetWire(),
        obstacles: obstaclesWire(),
        dt,
        max_duration: maxDuration,
      },
    });
    const n = traj.t.length;
    const stride = Math.max(1, Math.ceil(n / MAX_TRAJ_FRAMES));
    const picks = [];
    for (let i = 0; i < n; i += stride) picks.push(i);
    if (picks.at(-1) !== n - 1) picks.push(n - 1);
    const frames = await fkLinks(picks.map((i) => traj.joints[i]));
    state.traj = { ...traj, picks, frames };
    const m = traj.metrics || {};
    const ttt = typeof m.time_to_target === "number" ? `, time to target ${m.time_to_target.toFixed(2)} s` : "";
    $("traj-status").textContent = `${traj.status}: ${traj.reason} (${n} samples${ttt})`;
    $("traj-status").dataset.status = traj.status;
    const slider = $("traj-time");
    slider.max = String(picks.length - 1);
    slider.value = "0";
    slider.disabled = false;
    $("traj-play").disabled = false;
    view.setPath(traj.ee_position);
    enterTrajectory();
    showSample(0);
  } catch (err) {
    $("traj-status").textContent = `trajectory: ${err.message}`;
    setStatus(`trajectory: ${err.message}`, "error");
  } finally {
    button.disabled = false;
  }
});

function enterTrajectory() {
  state.mode = "trajectory";
  view.showGhosts([]);
}

function leaveTrajectory() {
  stopPlayback();
  state.mode = "ik";
  markAlpha($("circle"), null);
}

function showSample(k) {
  const traj = state.traj;
  if (!traj) return;
  if (state.mode !== "trajectory") enterTrajectory();
  const i = traj.picks[k];
  view.showArm(traj.frames[k], { ok: true });
  showJoints(traj.joints[i]);
  $("traj-time").value = String(k);
  $("traj-time-out").textContent = `${traj.t[i].toFixed(2)} s`;
  $("traj-time-out").dataset.index = String(i);
  drawAlphaPlot($("alpha-plot"), traj.t, traj.alpha, i);
  markAlpha($("circle"), traj.alpha[i]);
}

$("traj-time").addEventListener("input", (e) => {
  stopPlayback();
  showSample(Number(e.target.value));
});

let playHandle = null;
function stopPlayback() {
  if (playHandle !== null) cancelAnimationFrame(playHandle);
  playHandle = null;
  state.playing = false;
  $("traj-play").textContent = "play";
}

$("traj-play").addEventListener("click", () => {
  const traj = state.traj;
  if (!traj) return;
  if (state.playing) {
    stopPlayback();
    return;
  }
  state.playing = true;
  $("traj-play").textContent = "pause";
  delete $("traj-play").dataset.finished;
  let k = Number($("traj-time").value);
  if (k >= traj.picks.length - 1) k = 0;
  const speed = Number($("traj-speed").value) || 1;
  const t0 = performance.now() - (traj.t[traj.picks[k]] * 1000) / speed;
  const tick = (now) => {
    const t = ((now - t0) / 1000) * speed;
    while (k < traj.picks.length - 1 && traj.t[traj.picks[k + 1]] <= t) k += 1;
    showSample(k);
    if (k >= traj.picks.length - 1) {
      stopPlayback();
      $("traj-play").dataset.finished = "true";
      return;
    }
    playHandle = requestAnimationFrame(tick);
  };
  playHandle = requestAnimationFrame(tick);
});

// ---- jobs -----------------------------------------------------------------------------

$("job-form").addEventListener("submit", async (e) => {
  e.preventDefault();
  const f = new FormData(e.target);
  const body = {
    robot: state.robotName,
    experiments: Number(f.get("experiments")),
    seed: Number(f.get("seed")),
    params: { max_duration: Number(f.get("max_duration")) },
    scenario: { variant: String(f.get("variant")) },
    export: { format: String(f.get("format")) },
  };
  try {
    const job = await api("/v1/jobs", { method: "POST", body });
    setStatus(`job ${job.id.slice(0, 8)} queued`, "ok");
    pollJobs();
  } catch (err) {
    setStatus(`job: ${err.message}`, "error");
  }
});

function jobRow(job) {
  const tr = document.createElement("tr");
  tr.dataset.id = job.id;
  tr.dataset.status = job.status;
  const { done, total } = job.progress;
  const ended = ["succeeded", "failed", "cancelled"].includes(job.status);
  tr.innerHTML =
    `<td title="${job.id}"><code>${job.id.slice(0, 8)}</code></td>` +
    `<td class="job-status ${job.status}">${job.status}</td>` +
    `<td><progress max="${total}" value="${done}"></progress> <span class="num">${done}/${total}</span></td>`;
  const td = document.createElement("td");
  const report = Object.assign(document.createElement("button"), { type: "button", textContent: "report", disabled: !ended });
  report.title = ended ? "open the HTML report" : "the report exists once the job has ended";
  report.addEventListener("click", () => openReport(job.id));
  td.appendChild(report);
  tr.appendChild(td);
  return tr;
}

async function openReport(id) {
  const tab = window.open("", "_blank");
  try {
    const html = await apiText(`/v1/jobs/${id}/report`);
    const url = URL.createObjectURL(new Blob([html], { type: "text/html" }));
    if (tab) tab.location.href = url;
    else window.location.href = url;
  } catch (err) {
    if (tab) tab.close();
    setStatus(`report: ${err.message}`, "error");
  }
}

let pollTimer = null;
async function pollJobs() {
  clearTimeout(pollTimer);
  try {
    const page = await api("/v1/jobs?limit=10");
    const tbody = $("jobs").querySelector("tbody");
    tbody.replaceChildren(...page.jobs.map(jobRow));
    const active = page.jobs.some((j) => j.status === "queued" || j.status === "running");
    pollTimer = setTimeout(pollJobs, active ? JOB_POLL_MS : JOB_POLL_MS * 4);
  } catch (err) {
    $("jobs").querySelector("tbody").innerHTML = `<tr><td colspan="4" class="error">${err.message}</td></tr>`;
    pollTimer = setTimeout(pollJobs, JOB_POLL_MS * 4);
  }
}

// ---- start-up -------------------------------------------------------------------------

async function loadRobot(name) {
  state.robotName = name;
  state.robot = await api(`/v1/robots/${encodeURIComponent(name)}`);
  state.result = null;
  state.frames = [];
  state.shownJoints = null;
  state.start = null;
  state.traj = null;
  view.setPath(null);
  view.setRobot(state.robot);
  buildRedundancyFields();
  drawAlphaPlot($("alpha-plot"), null, null, null);
  solveSoon();
}

async function connect() {
  try {
    const robots = await api("/v1/robots");
    const select = $("robot");
    select.replaceChildren(
      ...robots.robots.map((r) => Object.assign(document.createElement("option"), { value: r.name, textContent: `${r.name} (${r.dof})` })),
    );
    select.value = state.robotName;
    await loadRobot(state.robotName);
    pollJobs();
    document.body.dataset.ready = "true";
  } catch (err) {
    setStatus(err.status === 401 ? "401: enter the API token" : err.message, "error");
  }
}

$("robot").addEventListener("change", (e) => loadRobot(e.target.value).catch((err) => setStatus(err.message, "error")));
$("token").value = getToken();
$("token").addEventListener("change", () => {
  setToken($("token").value.trim());
  connect();
});
syncTargetFields();
view.setTargetPose(state.target.position, quaternionOf(state.target.rpy));
view.attachGizmo(view.target);
connect();
