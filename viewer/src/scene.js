// The 3-D view: robot link capsules, branch ghosts, tool frame, target gizmo, obstacles,
// tool path. Z is up (the robot's base frame). Renders on demand.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { TransformControls } from "three/addons/controls/TransformControls.js";

const Y = new THREE.Vector3(0, 1, 0);
const GHOST_COLORS = [0x60a5fa, 0xa78bfa, 0x34d399, 0xfbbf24, 0xf472b6, 0x22d3ee, 0xa3e635, 0xfb923c];

/** A 4x4 row-major nested array (the wire "matrix") as a THREE.Matrix4. */
export function matrix4(rows) {
  const m = new THREE.Matrix4();
  m.set(...rows[0], ...rows[1], ...rows[2], ...rows[3]);
  return m;
}

class ArmModel {
  /** Capsules of every link with a radius, placed from link frames. */
  constructor(robot, material) {
    this.group = new THREE.Group();
    this.links = [];
    robot.links.forEach((link, i) => {
      if (!(link.radius > 0) || !link.segment) return;
      const point = new THREE.Vector3(...robot.joints[i].point);
      const a = new THREE.Vector3(...link.segment[0]).sub(point);
      const b = new THREE.Vector3(...link.segment[1]).sub(point);
      const length = a.distanceTo(b);
      const geometry =
        length > 1e-6
          ? new THREE.CapsuleGeometry(link.radius, length, 6, 16)
          : new THREE.SphereGeometry(link.radius, 16, 12);
      const mesh = new THREE.Mesh(geometry, material);
      mesh.name = link.name;
      this.group.add(mesh);
      this.links.push({ index: i, a, b, mesh, length });
    });
  }

  /** Place the capsules: ``frames`` are the FK link frames (wire poses), tool last. */
  update(frames) {
    const pa = new THREE.Vector3();
    const pb = new THREE.Vector3();
    for (const link of this.links) {
      const m = matrix4(frames[link.index].matrix);
      pa.copy(link.a).applyMatrix4(m);
      pb.copy(link.b).applyMatrix4(m);
      link.mesh.position.copy(pa).add(pb).multiplyScalar(0.5);
      if (link.length > 1e-6) {
        link.mesh.quaternion.setFromUnitVectors(Y, pb.clone().sub(pa).normalize());
      }
    }
  }

  dispose() {
    for (const link of this.links) link.mesh.geometry.dispose();
  }
}

export class RobotScene {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    container.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf3f4f6);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.01, 50);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(1.55, -0.85, 1.0);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x9ca3af, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(2, -1, 3);
    this.scene.add(sun);
    const grid = new THREE.GridHelper(2, 20, 0x9ca3af, 0xd1d5db);
    grid.rotation.x = Math.PI / 2;
    this.scene.add(grid);
    this.scene.add(new THREE.AxesHelper(0.25));

    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.target.set(0.3, 0.25, 0.3);
    this.controls.update();
    this.controls.addEventListener("change", () => this.render());

    this.gizmo = new TransformControls(this.camera, this.renderer.domElement);
    this.gizmo.setSize(0.8);
    this.gizmo.addEventListener("dragging-changed", (e) => {
      this.controls.enabled = !e.value;
      if (!e.value && this.onDragEnd) this.onDragEnd(this.gizmo.object);
    });
    this.gizmo.addEventListener("objectChange", () => {
      if (this.onDrag) this.onDrag(this.gizmo.object);
    });
    this.gizmo.addEventListener("change", () => this.render());
    this.scene.add(this.gizmo.getHelper());

    this.armMaterial = new THREE.MeshStandardMaterial({ color: 0x4b5563, metalness: 0.1, roughness: 0.55 });
    this.arm = null;
    this.ghosts = [];
    this.tool = new THREE.AxesHelper(0.12);
    this.tool.matrixAutoUpdate = false;
    this.tool.visible = false;
    this.scene.add(this.tool);

    this.target = new THREE.Group();
    this.target.name = "target";
    const targetAxes = new THREE.AxesHelper(0.09);
    const targetBall = new THREE.Mesh(
      new THREE.SphereGeometry(0.015, 16, 12),
      new THREE.MeshStandardMaterial({ color: 0x16a34a }),
    );
    targetBall.userData.pick = this.target;
    this.target.add(targetAxes, targetBall);
    this.scene.add(this.target);

    this.obstacleGroup = new THREE.Group();
    this.scene.add(this.obstacleGroup);
    this.obstacleMaterial = new THREE.MeshStandardMaterial({
      color: 0xdc2626,
      transparent: true,
      opacity: 0.55,
    });
    this.path = null;
    this.marker = null;

    this.raycaster = new THREE.Raycaster();
    let down = null;
    this.renderer.domElement.addEventListener("pointerdown", (e) => (down = [e.clientX, e.clientY]));
    this.renderer.domElement.addEventListener("pointerup", (e) => {
      if (!down || Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4) return;
      this.pick(e);
    });
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
  }

  resize() {
    const w = Math.max(this.container.clientWidth, 1);
    const h = Math.max(this.container.clientHeight, 1);
    this.renderer.setSize(w, h, false);
    this.renderer.domElement.style.width = "100%";
    this.renderer.domElement.style.height = "100%";
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    if (this._pending) return;
    this._pending = true;
    requestAnimationFrame(() => {
      this._pending = false;
      this.renderer.render(this.scene, this.camera);
    });
  }

  pick(event) {
    if (this.gizmo.dragging) return;
    const rect = this.renderer.domElement.getBoundingClientRect();
    const ndc = new THREE.Vector2(
      ((event.clientX - rect.left) / rect.width) * 2 - 1,
      -((event.clientY - rect.top) / rect.height) * 2 + 1,
    );
    this.raycaster.setFromCamera(ndc, this.camera);
    const hits = this.raycaster.intersectObjects([this.target, this.obstacleGroup], true);
    const hit = hits.find((h) => h.object.userData.pick);
    if (hit) this.attachGizmo(hit.object.userData.pick);
  }

  attachGizmo(object) {
    this.gizmo.attach(object);
    if (object !== this.target) this.gizmo.setMode("translate");
    this.render();
  }

  setRobot(robot) {
    if (this.arm) {
      this.scene.remove(this.arm.group);
      this.arm.dispose();
    }
    for (const g of this.ghosts) {
      this.scene.remove(g.group);
      g.dispose();
    }
    this.ghosts = [];
    this.robot = robot;
    this.arm = new ArmModel(robot, this.armMaterial);
    this.arm.group.visible = false;
    this.scene.add(this.arm.group);
    this.render();
  }

  /** Show the arm at ``frames`` (link frames, tool last); ``ok`` false greys it. */
  showArm(frames, { ok = true } = {}) {
    if (!this.arm) return;
    this.arm.update(frames);
    this.arm.group.visible = true;
    this.armMaterial.color.set(ok ? 0x4b5563 : 0xb0b4ba);
    this.tool.matrix.copy(matrix4(frames[frames.length - 1].matrix));
    this.tool.matrixWorldNeedsUpdate = true;
    this.tool.visible = true;
    this.render();
  }

  /** Translucent arms of the other branches' solutions. */
  showGhosts(framesList) {
    while (this.ghosts.length < framesList.length) {
      const color = GHOST_COLORS[this.ghosts.length % GHOST_COLORS.length];
      const material = new THREE.MeshStandardMaterial({ color, transparent: true, opacity: 0.22, depthWrite: false });
      const ghost = new ArmModel(this.robot, material);
      this.scene.add(ghost.group);
      this.ghosts.push(ghost);
    }
    this.ghosts.forEach((ghost, i) => {
      ghost.group.visible = i < framesList.length && framesList[i] !== null;
      if (ghost.group.visible) ghost.update(framesList[i]);
    });
    this.render();
  }

  setTargetPose(position, quaternion) {
    this.target.position.set(...position);
    this.target.quaternion.copy(quaternion);
    this.render();
  }

  /** Replace the obstacle spheres (keeps the gizmo on the one with the same id). */
  setObstacles(obstacles) {
    const attachedId = this.gizmo.object && this.gizmo.object.userData.obstacleId;
    for (const child of [...this.obstacleGroup.children]) {
      this.obstacleGroup.remove(child);
      child.geometry.dispose();
    }
    let reattach = null;
    for (const o of obstacles) {
      const mesh = new THREE.Mesh(new THREE.SphereGeometry(o.radius, 32, 16), this.obstacleMaterial);
      mesh.position.set(...o.center);
      mesh.userData = { obstacleId: o.id, pick: mesh };
      this.obstacleGroup.add(mesh);
      if (o.id === attachedId) reattach = mesh;
    }
    if (attachedId !== undefined && attachedId !== null) {
      if (reattach) this.gizmo.attach(reattach);
      else this.gizmo.detach();
    }
    this.render();
  }

  /** The tool path of a trajectory (``points``: [[x, y, z], ...]) or none. */
  setPath(points) {
    if (this.path) {
      this.scene.remove(this.path);
      this.path.geometry.dispose();
      this.path = null;
    }
    const pts = (points || []).filter((p) => p.every(Number.isFinite)).map((p) => new THREE.Vector3(...p));
    if (pts.length > 1) {
      const curve = new THREE.CatmullRomCurve3(pts);
      const geometry = new THREE.TubeGeometry(curve, Math.min(4 * pts.length, 800), 0.004, 6, false);
      this.path = new THREE.Mesh(geometry, new THREE.MeshBasicMaterial({ color: 0x2563eb }));
      this.path.name = "tool-path";
      this.scene.add(this.path);
    }
    this.render();
  }
}
