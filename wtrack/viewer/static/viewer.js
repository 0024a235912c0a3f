// wtrack viewer: every tracked person's skeleton in 3D over the floor, with the camera's frustum and a timeline.
// The scene comes either embedded (window.WTRACK_SCENE, `wtrack view`) or over a WebSocket (`wtrack track --serve`).
// World frame: metres, Z up (the result JSON's world; see wtrack/viewer/__init__.py for how it is built).
import * as THREE from 'three-bundle';

const LIVE_HISTORY = 3000; // frames kept for scrubbing back while live
const BONE_RADIUS = 0.022; // m
const JOINT_RADIUS = 0.035; // m

const $ = (id) => document.getElementById(id);
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
$('view').appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x15181d);
const camera = new THREE.PerspectiveCamera(50, 1, 0.05, 500);
camera.up.set(0, 0, 1);
const controls = new THREE.OrbitControls(camera, renderer.domElement);
controls.enableDamping = false;

const state = {
  info: null, // {fps, joint_parents, joint_names, camera, floor}
  frames: [], // input frame numbers on the timeline, ascending
  tracks: new Map(), // id -> {id, colour, height, rows: Map(frame -> {joints: Float32Array, lost})}
  visuals: new Map(), // id -> {group, bones, joints, label, checkbox}
  position: 0, // index into frames
  playing: false,
  follow: true, // live: stay on the newest frame
  live: false,
  latency: [],
  received: 0,
};

// --- static scene: floor grid and camera frustum -------------------------------------------------------------
let staticGroup = null;
function buildStatic() {
  if (staticGroup) scene.remove(staticGroup);
  staticGroup = new THREE.Group();
  const info = state.info;
  const f = info.floor;
  const grid = new THREE.GridHelper(f.size, Math.round(f.size), 0x55606e, 0x2c333c);
  grid.rotation.x = Math.PI / 2; // GridHelper lies in XZ; the world floor is XY
  grid.position.set(f.centre[0], f.centre[1], f.z);
  staticGroup.add(grid);
  const c = info.camera;
  if (c) {
    const p = [];
    const o = c.centre;
    for (let i = 0; i < 4; i++) p.push(...o, ...c.corners[i]);
    for (let i = 0; i < 4; i++) p.push(...c.corners[i], ...c.corners[(i + 1) % 4]);
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(p), 3));
    staticGroup.add(new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: 0xd0d4da })));
  }
  scene.add(staticGroup);
}

function frameView() {
  // Look at the people from behind and above the real camera.
  const info = state.info;
  const t = new THREE.Vector3(...info.target);
  const c = info.camera ? new THREE.Vector3(...info.camera.centre) : new THREE.Vector3(t.x, t.y - 6, t.z + 1);
  const back = c.clone().sub(t);
  back.z = 0;
  const d = Math.max(back.length(), 2.0);
  back.normalize();
  camera.position.copy(t).addScaledVector(back, d * 1.25);
  camera.position.z = c.z + 0.35 * d + 0.5;
  controls.target.copy(t);
  controls.update();
}

// --- one skeleton per track ----------------------------------------------------------------------------------
const boneGeometry = new THREE.CylinderGeometry(1, 1, 1, 8, 1); // unit radius, unit height along Y
const jointGeometry = new THREE.SphereGeometry(1, 12, 8);
const _m = new THREE.Matrix4();
const _q = new THREE.Quaternion();
const _a = new THREE.Vector3();
const _b = new THREE.Vector3();
const _d = new THREE.Vector3();
const _s = new THREE.Vector3();
const _y = new THREE.Vector3(0, 1, 0);

function labelSprite(text, colour) {
  const canvas = document.createElement('canvas');
  canvas.width = 128;
  canvas.height = 64;
  const g = canvas.getContext('2d');
  g.font = 'bold 40px sans-serif';
  g.textAlign = 'center';
  g.textBaseline = 'middle';
  g.lineWidth = 6;
  g.strokeStyle = '#000';
  g.strokeText(text, 64, 32);
  g.fillStyle = colour;
  g.fillText(text, 64, 32);
  const sprite = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(canvas), depthTest: false }));
  sprite.scale.set(0.4, 0.2, 1);
  return sprite;
}

function visualFor(track) {
  let v = state.visuals.get(track.id);
  if (v) return v;
  const parents = state.info.joint_parents;
  const nb = parents.filter((p) => p >= 0).length;
  const colour = new THREE.Color(track.colour);
  const group = new THREE.Group();
  const bones = new THREE.InstancedMesh(boneGeometry, new THREE.MeshBasicMaterial({ color: colour }), nb);
  const joints = new THREE.InstancedMesh(jointGeometry, new THREE.MeshBasicMaterial({ color: colour }), parents.length);
  bones.frustumCulled = joints.frustumCulled = false;
  const label = labelSprite(String(track.id), track.colour);
  group.add(bones, joints, label);
  scene.add(group);
  // A row in the track list: a toggle, the colour, the id and height.
  const row = document.createElement('label');
  row.className = 'track';
  const box = document.createElement('input');
  box.type = 'checkbox';
  box.checked = true;
  box.dataset.id = track.id;
  box.addEventListener('change', () => draw());
  const swatch = document.createElement('span');
  swatch.className = 'swatch';
  swatch.style.background = track.colour;
  const text = document.createElement('span');
  text.textContent = `id ${track.id}` + (track.height ? ` · ${track.height.toFixed(2)} m` : '');
  row.append(box, swatch, text);
  $('tracks').appendChild(row);
  v = { group, bones, joints, label, checkbox: box };
  state.visuals.set(track.id, v);
  return v;
}

function pose(v, joints, lost) {
  const parents = state.info.joint_parents;
  let k = 0;
  for (let j = 0; j < parents.length; j++) {
    _a.fromArray(joints, 3 * j);
    _m.makeScale(JOINT_RADIUS, JOINT_RADIUS, JOINT_RADIUS).setPosition(_a);
    v.joints.setMatrixAt(j, _m);
    const p = parents[j];
    if (p < 0) continue;
    _b.fromArray(joints, 3 * p);
    _d.subVectors(_a, _b);
    const len = _d.length();
    _q.setFromUnitVectors(_y, len > 1e-9 ? _d.divideScalar(len) : _y);
    _s.set(BONE_RADIUS, len, BONE_RADIUS);
    _m.compose(_b.add(_a).multiplyScalar(0.5), _q, _s);
    v.bones.setMatrixAt(k++, _m);
  }
  v.bones.instanceMatrix.needsUpdate = v.joints.instanceMatrix.needsUpdate = true;
  // A lost (extrapolated) frame is drawn faded.
  v.bones.material.transparent = v.joints.material.transparent = lost;
  v.bones.material.opacity = v.joints.material.opacity = lost ? 0.35 : 1.0;
  let top = 0;
  for (let j = 1; j < parents.length; j++) if (joints[3 * j + 2] > joints[3 * top + 2]) top = j;
  v.label.position.set(joints[3 * top], joints[3 * top + 1], joints[3 * top + 2] + 0.22);
}

// --- timeline ------------------------------------------------------------------------------------------------
function draw() {
  const n = state.frames.length;
  const frame = n ? state.frames[Math.min(state.position, n - 1)] : null;
  let shown = 0;
  for (const track of state.tracks.values()) {
    const v = visualFor(track);
    const row = frame === null ? undefined : track.rows.get(frame);
    v.group.visible = row !== undefined && v.checkbox.checked;
    if (v.group.visible) {
      pose(v, row.joints, row.lost);
      shown++;
    }
  }
  $('slider').max = Math.max(n - 1, 0);
  $('slider').value = state.position;
  const fps = state.info ? state.info.fps : 30;
  $('frame').textContent =
    frame === null ? 'no frames' : `frame ${frame} · ${(frame / fps).toFixed(2)} s · ${shown} shown`;
  const video = $('video');
  if (video && frame !== null && video.readyState >= 1 && !state.playing) video.currentTime = frame / fps;
  renderer.render(scene, camera);
  window.wtrackFrame = frame; // read by the tests
}

function setPosition(i) {
  state.position = Math.max(0, Math.min(i, state.frames.length - 1));
  state.follow = state.position === state.frames.length - 1;
  draw();
}

function pause() {
  state.playing = false;
  $('play').textContent = '▶';
  const video = $('video');
  if (video) video.pause();
}

$('slider').addEventListener('input', (e) => {
  pause();
  setPosition(Number(e.target.value));
});
$('play').addEventListener('click', () => {
  state.playing = !state.playing;
  if (state.playing && state.position >= state.frames.length - 1) state.position = 0;
  $('play').textContent = state.playing ? '❚❚' : '▶';
  const video = $('video');
  if (video) state.playing ? video.play().catch(() => {}) : video.pause();
});
window.addEventListener('keydown', (e) => {
  if (e.key === ' ') $('play').click();
  else if (e.key === 'ArrowRight') setPosition(state.position + 1);
  else if (e.key === 'ArrowLeft') setPosition(state.position - 1);
  else return;
  e.preventDefault();
});

let last = performance.now();
let carry = 0;
function tick(now) {
  if (state.playing && !state.live && state.frames.length) {
    carry += ((now - last) / 1000) * state.info.fps * Number($('speed').value);
    const steps = Math.floor(carry);
    if (steps > 0) {
      carry -= steps;
      if (state.position + steps >= state.frames.length) pause();
      setPosition(state.position + steps);
    }
  }
  last = now;
  renderer.render(scene, camera);
  requestAnimationFrame(tick);
}

function resize() {
  const w = window.innerWidth;
  const h = window.innerHeight;
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  draw();
}
window.addEventListener('resize', resize);
controls.addEventListener('change', () => renderer.render(scene, camera));

// --- data in ----------------------------------------------------------------------------------------------------
function addTrackRow(t, frame, joints, lost) {
  let track = state.tracks.get(t.id);
  if (!track) {
    track = { id: t.id, colour: t.colour, height: t.height, rows: new Map() };
    state.tracks.set(t.id, track);
  }
  track.height = t.height ?? track.height;
  track.rows.set(frame, { joints: Float32Array.from(joints), lost });
}

function loadScene(s) {
  state.info = s;
  for (const t of s.tracks) {
    for (let k = 0; k < t.frames.length; k++) addTrackRow(t, t.frames[k], t.joints[k], t.lost[k] === 1);
  }
  state.frames = s.frames.slice();
  buildStatic();
  frameView();
  $('title').textContent = s.title || 'wtrack';
  const start = Number(new URLSearchParams(location.search).get('position') || 0);
  state.position = Math.min(start, Math.max(state.frames.length - 1, 0));
  resize();
}

function connect(url) {
  state.live = true;
  $('live').hidden = false;
  const ws = new WebSocket(url);
  ws.onmessage = (e) => {
    const m = JSON.parse(e.data);
    if (m.type === 'hello') {
      loadScene(m.scene);
      $('live').textContent = 'live · connected, waiting for frames';
      return;
    }
    if (m.type === 'camera') {
      // The self-calibration moved the world: a new floor and frustum (the view stays where the user put it).
      Object.assign(state.info, { camera: m.scene.camera, floor: m.scene.floor, target: m.scene.target });
      buildStatic();
      return;
    }
    if (m.type !== 'frame') return;
    for (const p of m.persons) addTrackRow(p, m.index, p.joints, p.lost === 1);
    state.frames.push(m.index);
    while (state.frames.length > LIVE_HISTORY) {
      const old = state.frames.shift();
      for (const t of state.tracks.values()) t.rows.delete(old);
      state.position = Math.max(state.position - 1, 0);
    }
    state.received++;
    const latency = Date.now() - m.t_read * 1000; // frame read -> drawn (same machine's clock)
    state.latency.push(latency);
    if (state.latency.length > 30) state.latency.shift();
    const mean = state.latency.reduce((a, b) => a + b, 0) / state.latency.length;
    $('live').textContent = `live · latency ${mean.toFixed(0)} ms · ${state.received} frames · ${m.dropped} dropped`;
    if (state.follow) state.position = state.frames.length - 1;
    draw();
  };
  ws.onerror = () => {
    $('live').textContent = `live · cannot reach ${url}`;
  };
  ws.onclose = () => {
    $('live').textContent += ' · stream ended';
  };
}

if (window.WTRACK_SCENE) loadScene(window.WTRACK_SCENE);
else connect(`ws://${location.host}/stream`);
requestAnimationFrame(tick);
window.wtrackReady = true;
