// phasedna web page: upload, browse, compare, see the eigenfunctions. Talks to the same-origin
// /v1 API only; every script it loads is shipped with the server.
import * as THREE from "three";
import { OrbitControls } from "/static/vendor/three/OrbitControls.js";

const $ = (id) => document.getElementById(id);
const PAGE_SIZE = 12;
const KEY_STORE = "phasedna.apiKey";

// ---------------------------------------------------------------------------- API access
class Problem extends Error {
  constructor(status, body) {
    super(body.detail || `HTTP ${status}`);
    this.status = status;
    this.code = body.code || "http_error";
    this.detail = body.detail || `the server answered HTTP ${status}`;
  }
  get text() { return `${this.detail} (${this.code}, HTTP ${this.status})`; }
}

async function api(path, options = {}) {
  const headers = new Headers(options.headers || {});
  const key = localStorage.getItem(KEY_STORE);
  if (key) headers.set("Authorization", `Bearer ${key}`);
  let response;
  try {
    response = await fetch(path, { ...options, headers });
  } catch (err) {
    throw new Problem(0, { code: "network", detail: `the server could not be reached (${err})` });
  }
  if (!response.ok) {
    let body;
    try { body = await response.json(); } catch { body = { detail: response.statusText }; }
    throw new Problem(response.status, body);
  }
  return response;
}
const getJSON = async (path) => (await api(path)).json();
const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));
const errorText = (err) => (err instanceof Problem ? err.text : String(err));

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k === "dataset") Object.assign(node.dataset, v);
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c);
  return node;
}

// what the loader repaired in the file's mesh: {"duplicate_faces": 2} -> "2 duplicate faces"
function repairsText(repairs) {
  const parts = Object.entries(repairs || {}).map(([k, n]) => `${n} ${k.replaceAll("_", " ")}`);
  return parts.length ? parts.join(", ") : "none";
}

function topologyText(t) {
  const parts = [`genus ${t.genus}`];
  if (t.n_boundaries) parts.push(`${t.n_boundaries} boundary loops`);
  if (t.n_components > 1) parts.push(`${t.n_components} components`);
  parts.push(`${t.n_vertices} vertices`);
  return parts.join(", ");
}

function meshCard(mesh, extra) {
  const card = el("a", { class: "mesh-card", href: `#/mesh/${mesh.id}`,
                         dataset: { meshId: mesh.id } },
    el("img", { src: `/v1/meshes/${mesh.id}/thumbnail.png?size=160`, alt: mesh.name,
                loading: "lazy" }),
    el("div", { class: "name", title: mesh.name }, mesh.name));
  if (mesh.label) card.append(el("div", { class: "meta" }, `label: ${mesh.label}`));
  if (mesh.topology) card.append(el("div", { class: "meta" }, topologyText(mesh.topology)));
  if (mesh.status) {
    card.append(el("div", { class: `meta status-${mesh.status}`, dataset: { status: mesh.status } },
                   mesh.status));
  }
  if (extra) card.append(extra);
  return card;
}

// ----------------------------------------------------------------------------- upload
async function waitForJob(jobId, onStatus) {
  for (;;) {
    const job = await getJSON(`/v1/jobs/${jobId}`);
    onStatus(job);
    if (job.status === "done" || job.status === "failed") return job;
    await sleep(1000);
  }
}

async function uploadOne(file) {
  const item = el("li", { dataset: { file: file.name, status: "uploading" } },
                  `${file.name}: uploading…`);
  $("upload-log").prepend(item);
  const form = new FormData();
  form.append("file", file, file.name);
  const label = $("upload-label").value.trim();
  if (label) form.append("label", label);
  form.append("collection", $("upload-collection").value.trim() || "default");
  const show = (status, text, cls = "") => {
    item.dataset.status = status;
    item.className = cls;
    item.textContent = `${file.name}: ${text}`;
  };
  try {
    const response = await api("/v1/meshes", { method: "POST", body: form });
    const body = await response.json();
    item.dataset.meshId = body.mesh.id;
    const link = () => el("a", { href: `#/mesh/${body.mesh.id}` }, " open");
    if (!body.created) {
      show(body.mesh.status, `already stored (${body.mesh.status})`, "ok");
      item.append(link());
      return;
    }
    refreshGrid();
    const job = await waitForJob(body.job_id, (j) =>
      show(j.status, `${j.status}${j.attempts ? ` (attempt ${j.attempts})` : ""}…`));
    if (job.status === "done") {
      show("done", `done — ${topologyText(body.mesh.topology)}`, "ok");
      item.append(link());
    } else {
      show("failed", `failed: ${job.error_message} (${job.error_code})`, "error");
    }
    refreshGrid();
  } catch (err) {
    show("error", errorText(err), "error");
  }
}

function setUpUpload() {
  const zone = $("drop-zone");
  const take = (files) => { for (const f of files) uploadOne(f); };
  zone.addEventListener("dragover", (e) => { e.preventDefault(); zone.classList.add("over"); });
  zone.addEventListener("dragleave", () => zone.classList.remove("over"));
  zone.addEventListener("drop", (e) => {
    e.preventDefault();
    zone.classList.remove("over");
    take(e.dataTransfer.files);
  });
  $("file-input").addEventListener("change", (e) => { take(e.target.files); e.target.value = ""; });
}

// ------------------------------------------------------------------------- collection
let pageOffset = 0;

async function refreshGrid() {
  const params = new URLSearchParams({ offset: pageOffset, limit: PAGE_SIZE });
  const label = $("filter-label").value.trim();
  if (label) params.set("label", label);
  const grid = $("mesh-grid");
  try {
    const page = await getJSON(`/v1/meshes?${params}`);
    grid.replaceChildren(...page.items.map((m) => meshCard(m)));
    if (!page.items.length) grid.append(el("p", { class: "legend" }, "no meshes yet"));
    const last = Math.min(page.offset + page.items.length, page.total);
    $("page-info").textContent = page.total
      ? `${page.offset + 1}–${last} of ${page.total}` : "0 meshes";
    $("prev-page").disabled = page.offset === 0;
    $("next-page").disabled = last >= page.total;
  } catch (err) {
    grid.replaceChildren(el("p", { class: "error" }, errorText(err)));
  }
}

function setUpGrid() {
  let timer;
  $("filter-label").addEventListener("input", () => {
    clearTimeout(timer);
    timer = setTimeout(() => { pageOffset = 0; refreshGrid(); }, 250);
  });
  $("refresh").addEventListener("click", refreshGrid);
  $("prev-page").addEventListener("click", () => {
    pageOffset = Math.max(0, pageOffset - PAGE_SIZE); refreshGrid();
  });
  $("next-page").addEventListener("click", () => { pageOffset += PAGE_SIZE; refreshGrid(); });
}

// ---------------------------------------------------------------------------- 3D view
const VERTEX_SHADER = `
attribute vec2 phaseVec;
attribute float modulus;
varying vec2 vPhase;
varying float vModulus;
varying vec3 vNormal;
void main() {
  vPhase = phaseVec;
  vModulus = modulus;
  vNormal = normalize(normalMatrix * normal);
  gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
}`;
const FRAGMENT_SHADER = `
uniform float levels;
uniform float contours;
varying vec2 vPhase;
varying float vModulus;
varying vec3 vNormal;
void main() {
  float t = atan(vPhase.y, vPhase.x) / 6.28318530718;
  vec3 colour = 0.5 + 0.45 * cos(6.28318530718 * (t + vec3(0.0, 0.333, 0.667)));
  float f = vModulus * (levels + 1.0);
  float d = abs(fract(f - 0.5) - 0.5) / max(fwidth(f), 1e-6);
  float inside = step(0.5, f) * step(f, levels + 0.5);
  float line = contours * inside * (1.0 - smoothstep(0.5, 1.5, d));
  float light = 0.35 + 0.65 * abs(normalize(vNormal).z);
  gl_FragColor = vec4(colour * light * (1.0 - 0.75 * line), 1.0);
}`;

class Viewer {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setClearColor(0xffffff);
    container.replaceChildren(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 1000);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener("change", () => this.draw());
    this.frames = 0;
    new ResizeObserver(() => this.resize()).observe(container);
  }

  resize() {
    const w = this.container.clientWidth, h = this.container.clientHeight;
    if (!w || !h) return;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.draw();
  }

  setGeometry(geometry) {
    this.scene.clear();
    const g = new THREE.BufferGeometry();
    const positions = new Float32Array(geometry.vertices);
    g.setAttribute("position", new THREE.BufferAttribute(positions, 3));
    g.setIndex(geometry.faces);
    g.computeVertexNormals();
    g.computeBoundingSphere();
    const n = geometry.n_vertices;
    g.setAttribute("phaseVec", new THREE.BufferAttribute(new Float32Array(2 * n).fill(1), 2));
    g.setAttribute("modulus", new THREE.BufferAttribute(new Float32Array(n), 1));
    this.geometry = g;
    this.positions = positions;
    this.material = new THREE.ShaderMaterial({
      vertexShader: VERTEX_SHADER, fragmentShader: FRAGMENT_SHADER,
      uniforms: { levels: { value: 8.0 }, contours: { value: 1.0 } }, side: THREE.DoubleSide,
      polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
    });
    this.scene.add(new THREE.Mesh(g, this.material));
    this.overlay = new THREE.Group();
    this.scene.add(this.overlay);
    const { center, radius } = g.boundingSphere;
    this.radius = radius || 1;
    this.controls.target.copy(center);
    this.camera.near = this.radius / 100;
    this.camera.far = this.radius * 100;
    this.camera.position.copy(center).add(new THREE.Vector3(1.2, 0.9, 2.4).multiplyScalar(
      this.radius * 1.25));
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.resize();
  }

  setField(field) {
    const phaseVec = this.geometry.getAttribute("phaseVec");
    const modulus = this.geometry.getAttribute("modulus");
    let lo = Infinity, hi = -Infinity;
    for (const m of field.modulus) { lo = Math.min(lo, m); hi = Math.max(hi, m); }
    const flat = !(hi - lo > 1e-6 * hi);
    this.material.uniforms.contours.value = flat ? 0.0 : 1.0;
    for (let i = 0; i < field.n_vertices; i++) {
      phaseVec.setXY(i, Math.cos(field.phase[i]), Math.sin(field.phase[i]));
      modulus.setX(i, flat ? 0.5 : (field.modulus[i] - lo) / (hi - lo));
    }
    phaseVec.needsUpdate = true;
    modulus.needsUpdate = true;
    this.overlay.clear();
    const r = this.radius * 0.022;
    const sphere = new THREE.SphereGeometry(r, 12, 8);
    // zeros are drawn over the surface, so that those on the far side show through as well
    const plus = new THREE.MeshBasicMaterial({ color: 0xd01818, depthTest: false });
    const minus = new THREE.MeshBasicMaterial({ color: 0x1838d8, depthTest: false });
    field.zeros.points.forEach((p, j) => {
      const m = new THREE.Mesh(sphere, field.zeros.indices[j] > 0 ? plus : minus);
      m.renderOrder = 2;
      m.position.set(p[0], p[1], p[2] || 0);
      this.overlay.add(m);
    });
    const cutMaterial = new THREE.LineDashedMaterial({ color: 0x111111, dashSize: r * 1.5,
                                                       gapSize: r });
    for (const cut of field.cuts) {
      const idx = cut.closed ? [...cut.vertices, cut.vertices[0]] : cut.vertices;
      const pts = idx.map((v) => new THREE.Vector3(this.positions[3 * v],
        this.positions[3 * v + 1], this.positions[3 * v + 2]));
      const line = new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts), cutMaterial);
      line.computeLineDistances();
      this.overlay.add(line);
    }
    this.draw();
  }

  draw() {
    this.renderer.render(this.scene, this.camera);
    this.frames += 1;
    this.container.dataset.frames = String(this.frames);
  }
}

// -------------------------------------------------------------------------- mesh page
let current = null; // { id, mesh, viewer, phases, seq }

function formatPhase(b) {
  return `${(b / Math.PI).toFixed(2)}π`;
}

function eigenfunctionQuery() {
  const params = new URLSearchParams();
  for (const b of current.phases) params.append("phases", b.toFixed(4));
  return params;
}

function buildSliders(n) {
  const box = $("phase-sliders");
  box.replaceChildren();
  if (!n) {
    box.append(el("p", { class: "legend" },
      "no homology generators: the bundle is trivial, the eigenfunctions are real"));
    return;
  }
  for (let j = 0; j < n; j++) {
    const value = el("span", { class: "phase-value" }, formatPhase(current.phases[j]));
    const input = el("input", { type: "range", min: "0", max: (2 * Math.PI).toFixed(4),
                                step: "any", value: current.phases[j],
                                class: "phase-slider", dataset: { generator: j } });
    input.addEventListener("input", () => {
      current.phases[j] = Number(input.value);
      value.textContent = formatPhase(current.phases[j]);
      scheduleEigenfunction();
    });
    box.append(el("label", {}, `phase across generator ${j}`, input, value));
  }
}

let eigTimer;
function scheduleEigenfunction() {
  clearTimeout(eigTimer);
  eigTimer = setTimeout(loadEigenfunction, 200);
}

async function loadEigenfunction() {
  const state = current;
  const seq = ++state.seq;
  const info = $("eig-info");
  const index = Number($("eig-index").value || 0);
  const query = eigenfunctionQuery();
  info.dataset.state = "loading";
  info.textContent = "computing…";
  $("eig-png-link").href = `/v1/meshes/${state.id}/eigenfunctions/${index}.png?${query}`;
  $("eig-json-link").href = `/v1/meshes/${state.id}/eigenfunctions/${index}?${query}`;
  try {
    const field = await getJSON(`/v1/meshes/${state.id}/eigenfunctions/${index}?${query}`);
    if (state !== current || seq !== state.seq) return;
    if (!state.slidersBuilt) {
      state.phases = field.phases.slice();
      state.slidersBuilt = true;
      if (state.phases.length) {
        // open on a complex eigenfunction: a quarter turn across the shortest generator
        state.phases[0] = Math.PI / 2;
        buildSliders(state.phases.length);
        loadEigenfunction();
        return;
      }
      buildSliders(0);
    }
    if (state.viewer) state.viewer.setField(field);
    info.dataset.state = "ready";
    info.dataset.phases = field.phases.map((b) => b.toFixed(4)).join(",");
    info.dataset.eigenvalue = String(field.eigenvalue);
    info.dataset.zeros = String(field.zeros.n_zeros);
    info.textContent = `λ = ${field.eigenvalue.toPrecision(5)} · ${field.zeros.n_zeros} zeros, `
      + `index sum ${field.zeros.index_sum}`;
  } catch (err) {
    if (state !== current || seq !== state.seq) return;
    info.dataset.state = "error";
    info.textContent = errorText(err);
  }
}

async function loadImage(img, path, message) {
  try {
    const blob = await (await api(path)).blob();
    img.src = URL.createObjectURL(blob);
    img.dataset.loaded = path;
    message.textContent = "";
    message.className = "";
  } catch (err) {
    message.textContent = errorText(err);
    message.className = "error";
  }
}

async function loadNeighbors(state) {
  const box = $("neighbors");
  box.replaceChildren(el("p", { class: "legend" }, "loading…"));
  const config = await getJSON("/v1/config");
  const blocks = [];
  for (const kind of config.kinds) {
    const list = el("div", { class: "neighbor-list" });
    const block = el("div", { class: "kind-block", dataset: { kind } }, el("h4", {}, kind), list);
    blocks.push(block);
    try {
      const found = await getJSON(`/v1/meshes/${state.id}/neighbors?k=6&kind=${kind}`);
      if (!found.neighbors.length) list.append(el("p", { class: "legend" }, "no other meshes"));
      for (const n of found.neighbors) {
        list.append(meshCard(n, el("div", { class: "meta distance" },
                                   `distance ${n.distance.toPrecision(4)}`)));
      }
    } catch (err) {
      list.append(el("p", { class: "error" }, errorText(err)));
    }
  }
  if (state === current) box.replaceChildren(...blocks);
  const select = $("query-kind");
  select.replaceChildren(...config.kinds.map((k) => el("option", { value: k }, k)));
}

async function loadNodal() {
  const state = current;
  const list = $("nodal-list");
  list.replaceChildren(el("li", {}, "computing…"));
  try {
    const nodal = await getJSON(`/v1/meshes/${state.id}/nodal`);
    if (state !== current) return;
    if (!nodal.cycles.length) list.replaceChildren(el("li", {}, "no generators"));
    else {
      list.replaceChildren(...nodal.cycles.map((c) => el("li", {},
        `class [${c.homology_class.join(" ")}], length ${c.length.toPrecision(4)}, `
        + `${c.curves.length} curve(s), λ = ${c.eigenvalue.toPrecision(4)}`)));
    }
  } catch (err) {
    list.replaceChildren(el("li", { class: "error" }, errorText(err)));
  }
}

async function search() {
  const file = $("query-file").files[0];
  const message = $("query-message");
  if (!file) { message.textContent = "choose a query mesh first"; return; }
  const form = new FormData();
  form.append("file", file, file.name);
  form.append("kind", $("query-kind").value);
  form.append("k", "6");
  form.append("collection", current.mesh.collection);
  message.textContent = "computing the query descriptor…";
  message.className = "";
  try {
    const found = await (await api("/v1/search", { method: "POST", body: form })).json();
    message.textContent = `${found.neighbors.length} nearest (${found.kind}), query `
      + topologyText(found.topology);
    $("query-results").replaceChildren(...found.neighbors.map((n) => meshCard(n,
      el("div", { class: "meta distance" }, `distance ${n.distance.toPrecision(4)}`))));
  } catch (err) {
    message.textContent = errorText(err);
    message.className = "error";
  }
}

async function showMesh(id) {
  $("home").hidden = true;
  $("mesh-view").hidden = false;
  const state = { id, seq: 0, phases: [], slidersBuilt: false };
  current = state;
  $("phase-sliders").replaceChildren();
  $("neighbors").replaceChildren();
  $("nodal-list").replaceChildren();
  $("query-results").replaceChildren();
  $("eig-info").textContent = "";
  $("eig-info").dataset.state = "idle";
  let mesh;
  try {
    mesh = await getJSON(`/v1/meshes/${id}`);
  } catch (err) {
    $("mesh-title").textContent = errorText(err);
    return;
  }
  state.mesh = mesh;
  $("mesh-title").textContent = mesh.name + (mesh.label ? ` — ${mesh.label}` : "");
  const t = mesh.topology;
  $("mesh-topology").replaceChildren(...[
    ["vertices", t.n_vertices], ["faces", t.n_faces], ["genus", t.genus],
    ["boundary loops", t.n_boundaries], ["components", t.n_components],
    ["Euler characteristic", t.euler_characteristic], ["area", t.area.toPrecision(5)],
    ["format", mesh.format], ["collection", mesh.collection],
    ["repairs", repairsText(mesh.repairs)],
  ].map(([k, v]) => el("tr", {}, el("td", {}, k), el("td", {}, String(v)))));
  const select = $("eig-index");
  select.replaceChildren(...Array.from({ length: 12 }, (_, i) =>
    el("option", { value: i }, i === 0 ? "0 (lowest)" : String(i))));
  select.value = "2";
  try {
    state.viewer = new Viewer($("viewer"));
    state.viewer.setGeometry(await getJSON(`/v1/meshes/${id}/geometry`));
  } catch (err) {
    state.viewer = null;
    $("viewer").replaceChildren(el("p", { class: "error" },
      `3D view unavailable: ${errorText(err)}`));
  }
  loadEigenfunction();
  $("spectrum-img").removeAttribute("src");
  $("spectrum-info").textContent = "computing the sweep (17 phases per generator)…";
  loadImage($("spectrum-img"), `/v1/meshes/${id}/spectrum.png?steps=17&k=8`, $("spectrum-info"));
  // neighbours need the descriptors: wait for the job
  const status = $("mesh-status");
  while (state === current && mesh.status !== "done" && mesh.status !== "failed") {
    status.textContent = `descriptors: ${mesh.status}…`;
    status.className = `status-${mesh.status}`;
    await sleep(1500);
    mesh = await getJSON(`/v1/meshes/${id}`);
  }
  if (state !== current) return;
  status.textContent = `descriptors: ${mesh.status}`;
  status.className = `status-${mesh.status}`;
  status.dataset.status = mesh.status;
  if (mesh.status === "done") loadNeighbors(state);
  else $("neighbors").replaceChildren(el("p", { class: "error" },
    "the descriptor computation failed; no neighbours"));
}

function route() {
  const match = location.hash.match(/^#\/mesh\/([0-9a-f]{32})$/);
  if (match) { showMesh(match[1]); return; }
  current = null;
  $("mesh-view").hidden = true;
  $("home").hidden = false;
  refreshGrid();
}

function setUpMeshPage() {
  $("eig-index").addEventListener("change", loadEigenfunction);
  $("nodal-button").addEventListener("click", loadNodal);
  $("query-button").addEventListener("click", search);
  $("delete-mesh").addEventListener("click", async () => {
    if (!confirm("Delete this mesh with its descriptors?")) return;
    try {
      await api(`/v1/meshes/${current.id}`, { method: "DELETE" });
      location.hash = "#/";
    } catch (err) {
      $("mesh-status").textContent = errorText(err);
      $("mesh-status").className = "error";
    }
  });
}

const keyInput = $("api-key");
keyInput.value = localStorage.getItem(KEY_STORE) || "";
keyInput.addEventListener("change", () => {
  if (keyInput.value) localStorage.setItem(KEY_STORE, keyInput.value);
  else localStorage.removeItem(KEY_STORE);
});
setUpUpload();
setUpGrid();
setUpMeshPage();
window.addEventListener("hashchange", route);
route();
document.body.dataset.ready = "1";
