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

// the service's descriptor config, read once: its kinds, the default kind first
let configPromise = null;
function serviceConfig() {
  if (!configPromise) {
    configPromise = getJSON("/v1/config").then((config) => ({
      ...config,
      kinds: [config.default_kind, ...config.kinds.filter((k) => k !== config.default_kind)],
    }));
    configPromise.catch(() => { configPromise = null; });
  }
  return configPromise;
}

function fillKindMenu(select, config) {
  const chosen = select.value;
  select.replaceChildren(...config.kinds.map((k) => el("option", { value: k },
    k === config.default_kind ? `${k} (default)` : k)));
  select.value = chosen && config.kinds.includes(chosen) ? chosen : config.default_kind;
}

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

// A thumbnail with a note while the server draws it (a busy server can take a while), and
// a few retries when it answered with an error.
function thumbnail(mesh) {
  const note = el("span", { class: "thumb-note" }, "drawing…");
  const box = el("div", { class: "thumb", dataset: { state: "loading" } }, note);
  const src = `/v1/meshes/${mesh.id}/thumbnail.png?size=160`;
  const img = el("img", { src, alt: mesh.name, loading: "lazy" });
  let tries = 0;
  img.addEventListener("load", () => { box.dataset.state = "ready"; });
  img.addEventListener("error", () => {
    if (++tries <= 3) {
      note.textContent = "drawing… (the server is busy)";
      setTimeout(() => { img.src = `${src}&try=${tries}`; }, 2000 * tries);
    } else {
      box.dataset.state = "error";
      note.textContent = "no picture";
    }
  });
  box.prepend(img);
  return box;
}

function meshCard(mesh, extra) {
  const card = el("a", { class: "mesh-card", href: `#/mesh/${mesh.id}`,
                         dataset: { meshId: mesh.id, collection: mesh.collection || "" } },
    thumbnail(mesh),
    el("div", { class: "name", title: mesh.name }, mesh.name));
  if (mesh.collection) {
    card.append(el("div", { class: "meta collection" }, `collection: ${mesh.collection}`));
  }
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
    const link = () => [" · ", el("a", { href: `#/mesh/${body.mesh.id}` }, "open")];
    if (!body.created) {
      show(body.mesh.status, `already stored in ${body.mesh.collection} (${body.mesh.status})`,
           "ok");
      item.append(...link());
      return;
    }
    refreshCollections();
    refreshGrid();
    const job = await waitForJob(body.job_id, (j) =>
      show(j.status, `${j.status}${j.attempts ? ` (attempt ${j.attempts})` : ""}…`));
    if (job.status === "done") {
      show("done", `done — ${topologyText(body.mesh.topology)}`, "ok");
      item.append(...link());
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

// The collection menu (and the upload field's suggestions) from /v1/collections; the chosen
// collection stays chosen while it exists.
async function refreshCollections() {
  const select = $("filter-collection");
  try {
    const found = await getJSON("/v1/collections");
    const chosen = select.value;
    select.replaceChildren(
      el("option", { value: "" }, `all collections (${found.total})`),
      ...found.collections.map((c) => el("option", { value: c.name },
        `${c.name} (${c.n_meshes})`)));
    select.value = found.collections.some((c) => c.name === chosen) ? chosen : "";
    $("collection-names").replaceChildren(
      ...found.collections.map((c) => el("option", { value: c.name })));
    select.dataset.loaded = String(found.collections.length);
  } catch (err) {
    select.title = errorText(err);
  }
}

async function refreshGrid() {
  const params = new URLSearchParams({ offset: pageOffset, limit: PAGE_SIZE });
  const label = $("filter-label").value.trim();
  if (label) params.set("label", label);
  const collection = $("filter-collection").value;
  if (collection) params.set("collection", collection);
  const grid = $("mesh-grid");
  try {
    const page = await getJSON(`/v1/meshes?${params}`);
    grid.replaceChildren(...page.items.map((m) => meshCard(m)));
    if (!page.items.length) {
      grid.append(el("p", { class: "legend" }, label || collection
        ? "no meshes match" : "no meshes yet: drop some above"));
    }
    grid.dataset.collection = collection;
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
  $("filter-collection").addEventListener("change", () => { pageOffset = 0; refreshGrid(); });
  $("refresh").addEventListener("click", () => { refreshCollections(); refreshGrid(); });
  $("prev-page").addEventListener("click", () => {
    pageOffset = Math.max(0, pageOffset - PAGE_SIZE); refreshGrid();
  });
  $("next-page").addEventListener("click", () => { pageOffset += PAGE_SIZE; refreshGrid(); });
}

// ---------------------------------------------------------------------------- 3D view
// below this fraction of its largest modulus a function counts as zero (it has no phase):
// the pictures' rule too (service/retrieval/plots.py)
const OFF_MODULUS = 1e-6;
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
// the phase colour is looked up in the server's one cyclic table (/static/phase-colours.json,
// the PNG pictures' map too): entry i is the colour of the phase -pi + 2 pi i / N
const FRAGMENT_SHADER = `
uniform float levels;
uniform float contours;
uniform sampler2D phaseColours;
varying vec2 vPhase;
varying float vModulus;
varying vec3 vNormal;
void main() {
  float t = atan(vPhase.y, vPhase.x) / 6.28318530718 + 0.5;
  vec3 colour = texture2D(phaseColours, vec2(fract(t), 0.5)).rgb;
  colour = mix(vec3(0.82), colour, step(0.5, length(vPhase)));  // grey where f vanishes
  float f = vModulus * (levels + 1.0);
  float d = abs(fract(f - 0.5) - 0.5) / max(fwidth(f), 1e-6);
  float inside = step(0.5, f) * step(f, levels + 0.5);
  float line = contours * inside * (1.0 - smoothstep(0.5, 1.5, d));
  float light = 0.35 + 0.65 * abs(normalize(vNormal).z);
  gl_FragColor = vec4(colour * light * (1.0 - 0.75 * line), 1.0);
}`;

let phaseTexture = null;
async function phaseColourTexture() {
  if (!phaseTexture) {
    const table = await getJSON("/static/phase-colours.json");
    const n = table.rgb.length;
    const data = new Uint8Array(4 * n);
    table.rgb.forEach((c, i) => data.set([c[0], c[1], c[2], 255], 4 * i));
    const texture = new THREE.DataTexture(data, n, 1, THREE.RGBAFormat);
    texture.wrapS = THREE.RepeatWrapping;
    texture.magFilter = texture.minFilter = THREE.NearestFilter;
    texture.colorSpace = THREE.NoColorSpace;
    texture.needsUpdate = true;
    phaseTexture = texture;
  }
  return phaseTexture;
}

class Viewer {
  constructor(container, colours) {
    this.colours = colours;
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
      uniforms: { levels: { value: 8.0 }, contours: { value: 1.0 },
                  phaseColours: { value: this.colours } },
      side: THREE.DoubleSide,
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
    // where the function vanishes to rounding (other components of the mesh) it has no
    // phase: grey there, and the contours span the range where it lives
    let hi = 0;
    for (const m of field.modulus) hi = Math.max(hi, m);
    const off = OFF_MODULUS * hi;
    let lo = Infinity;
    for (const m of field.modulus) if (m > off) lo = Math.min(lo, m);
    const flat = !(hi - lo > 1e-6 * hi);
    this.material.uniforms.contours.value = flat ? 0.0 : 1.0;
    for (let i = 0; i < field.n_vertices; i++) {
      const m = field.modulus[i];
      if (m > off) phaseVec.setXY(i, Math.cos(field.phase[i]), Math.sin(field.phase[i]));
      else phaseVec.setXY(i, 0, 0);
      modulus.setX(i, m <= off ? 0.0 : flat ? 0.5 : (m - lo) / (hi - lo));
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

const MAX_INDEX = 31; // the server's largest eigenfunction index
const MENU_MODES = 12; // modes offered past the zero modes

// How many eigenvalues vanish at `phases`: one per component on which the bundle is trivial
// (no generator there, or every phase there a multiple of 2 pi); the server says the same in
// `zero_modes`, this predicts it before the first picture at new phases.
function predictZeroModes(field, phases) {
  const twisted = new Set();
  field.cuts.forEach((c, j) => {
    const b = phases[j] || 0;
    if (Math.abs(Math.atan2(Math.sin(b), Math.cos(b))) > 1e-3) twisted.add(c.component);
  });
  return (field.n_components || 1) - twisted.size;
}

// The eigenfunction menu: zero modes marked (their pictures are any mix of constants on the
// components), then MENU_MODES more.
function buildModeMenu(zeroModes, selected) {
  const select = $("eig-index");
  const n = Math.min(MAX_INDEX + 1, zeroModes + MENU_MODES);
  select.replaceChildren(...Array.from({ length: n }, (_, i) => {
    let text = String(i);
    if (i < zeroModes) text = `${i} · zero mode (λ = 0)`;
    else if (i === zeroModes) text = zeroModes ? `${i} · first non-zero` : `${i} (lowest)`;
    return el("option", { value: i, dataset: { zeroMode: i < zeroModes ? "1" : "0" } }, text);
  }));
  select.value = String(Math.min(selected, n - 1));
  select.dataset.zeroModes = String(zeroModes);
}

function formatPhase(b) {
  return `${(b / Math.PI).toFixed(2)}π`;
}

function eigenfunctionQuery() {
  const params = new URLSearchParams();
  for (const b of current.phases) params.append("phases", b.toFixed(4));
  return params;
}

function buildSliders(n, field) {
  const box = $("phase-sliders");
  box.replaceChildren();
  if (!n) {
    box.append(el("p", { class: "legend" },
      "no homology generators: the bundle is trivial, the eigenfunctions are real"));
    return;
  }
  // on a mesh of several components, say where each generator lies
  const where = (field.n_components || 1) > 1
    ? (j) => ` (component ${field.cuts[j].component})` : () => "";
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
    box.append(el("label", {}, `phase across generator ${j}${where(j)}`, input, value));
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
      // open on a complex eigenfunction (a quarter turn across the shortest generator), at
      // the first mode that is not a zero mode
      if (state.phases.length) state.phases[0] = Math.PI / 2;
      buildSliders(state.phases.length, field);
      const zeroModes = field.zero_modes === undefined ? 0
        : state.phases.length ? predictZeroModes(field, state.phases) : field.zero_modes;
      buildModeMenu(zeroModes, zeroModes);
      if (state.phases.length || zeroModes !== index) {
        loadEigenfunction();
        return;
      }
    }
    const zeroModes = field.zero_modes ?? 0;
    // until a mode is picked, show the first that is not a zero mode at the current phases
    // (a solid's count is only known from the server's answer)
    const first = Math.min(zeroModes, MAX_INDEX);
    if (state.autoIndex && index !== first) {
      buildModeMenu(zeroModes, first);
      loadEigenfunction();
      return;
    }
    if (String(zeroModes) !== $("eig-index").dataset.zeroModes) {
      buildModeMenu(zeroModes, index);
    }
    if (state.viewer) state.viewer.setField(field);
    const isZero = index < zeroModes;
    info.dataset.state = "ready";
    info.dataset.index = String(index);
    info.dataset.phases = field.phases.map((b) => b.toFixed(4)).join(",");
    info.dataset.eigenvalue = String(field.eigenvalue);
    info.dataset.zeros = String(field.zeros.n_zeros);
    info.dataset.zeroModes = String(zeroModes);
    info.dataset.zeroMode = isZero ? "1" : "0";
    info.textContent = `λ = ${field.eigenvalue.toPrecision(5)} · ${field.zeros.n_zeros} zeros, `
      + `index sum ${field.zeros.index_sum}`
      + (isZero ? ` · a zero mode: constant on its component${zeroModes > 1
        ? `, any mix of the ${zeroModes} zero modes is one` : ""}` : "");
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
  box.replaceChildren(el("p", { class: "legend" }, "loading the neighbours…"));
  let config;
  try {
    config = await serviceConfig();
  } catch (err) {
    box.replaceChildren(el("p", { class: "error" }, errorText(err)));
    return;
  }
  const blocks = [];
  for (const kind of config.kinds) {
    const list = el("div", { class: "neighbor-list" });
    const title = kind === config.default_kind ? `${kind} (the default kind)` : kind;
    const block = el("div", { class: "kind-block", dataset: { kind } }, el("h4", {}, title),
                     list);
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
}

async function loadNodal() {
  const state = current;
  const list = $("nodal-list");
  list.replaceChildren(el("li", {}, "computing…"));
  try {
    const nodal = await getJSON(`/v1/meshes/${state.id}/nodal`);
    if (state !== current) return;
    const parts = nodal.components || [];
    const several = (nodal.n_components || 1) > 1;
    const items = [];
    if (several) {
      const none = nodal.n_components - parts.length;
      items.push(el("li", { class: "legend", dataset: { note: "components" } },
        `${nodal.n_components} components: cycles of ${parts.length === 1
          ? "the one" : `each of the ${parts.length}`} with homology generators`
        + (parts.length ? ` (${parts.map((p) => `component ${p.component}, `
          + `${p.n_vertices} vertices`).join("; ")})` : "")
        + (none ? `; ${none === 1 ? "one has" : `${none} have`} none` : "")));
    }
    for (const p of parts) {
      if (p.skipped) {
        items.push(el("li", { class: "legend" }, `component ${p.component}: ${p.skipped}`));
      }
    }
    for (const c of nodal.cycles) {
      items.push(el("li", { class: "cycle", dataset: { component: c.component ?? 0 } },
        (several ? `component ${c.component}: ` : "")
        + `class [${c.homology_class.join(" ")}], length ${c.length.toPrecision(4)}, `
        + `${c.curves.length} curve(s), λ = ${c.eigenvalue.toPrecision(4)}`));
    }
    if (!nodal.cycles.length && !items.length) items.push(el("li", {}, "no generators"));
    list.replaceChildren(...items);
    list.dataset.cycles = String(nodal.cycles.length);
  } catch (err) {
    list.replaceChildren(el("li", { class: "error" }, errorText(err)));
  }
}

async function search() {
  const file = $("query-file").files[0];
  const message = $("query-message");
  const results = $("query-results");
  results.replaceChildren(); // a new search: the previous results go
  delete results.dataset.state;
  message.className = "";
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
    results.replaceChildren(...found.neighbors.map((n) => meshCard(n,
      el("div", { class: "meta distance" }, `distance ${n.distance.toPrecision(4)}`))));
    results.dataset.state = "done";
  } catch (err) {
    message.textContent = errorText(err);
    message.className = "error";
    results.dataset.state = "error";
  }
}

async function showMesh(id) {
  $("home").hidden = true;
  $("mesh-view").hidden = false;
  const state = { id, seq: 0, phases: [], slidersBuilt: false, autoIndex: true };
  current = state;
  $("phase-sliders").replaceChildren();
  $("neighbors").replaceChildren();
  $("nodal-list").replaceChildren();
  $("query-results").replaceChildren();
  $("query-message").textContent = "";
  $("eig-info").textContent = "";
  $("eig-info").dataset.state = "idle";
  $("viewer").replaceChildren(el("p", { class: "placeholder" }, "loading the mesh…"));
  $("viewer").dataset.state = "loading";
  serviceConfig().then((config) => fillKindMenu($("query-kind"), config)).catch(() => {});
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
  buildModeMenu(0, 0);
  delete $("eig-index").dataset.zeroModes; // not known until the first eigenfunction
  $("viewer").replaceChildren(el("p", { class: "placeholder" },
    `loading the 3D view (${t.n_vertices} vertices)…`));
  try {
    const [geometry, colours] = await Promise.all([
      getJSON(`/v1/meshes/${id}/geometry`), phaseColourTexture()]);
    if (state !== current) return;
    state.viewer = new Viewer($("viewer"), colours);
    state.viewer.setGeometry(geometry);
    $("viewer").dataset.state = "ready";
  } catch (err) {
    if (state !== current) return;
    state.viewer = null;
    $("viewer").dataset.state = "error";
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
  refreshCollections();
  refreshGrid();
}

function setUpMeshPage() {
  $("eig-index").addEventListener("change", () => {
    if (current) current.autoIndex = false; // a mode picked by hand stays picked
    loadEigenfunction();
  });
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
