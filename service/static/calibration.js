// The calibration panel: GET /v1/collections/{name}/calibration as a table of block scales.
// Self-contained (its own card in index.html); reads nothing from app.js.

const $ = (id) => document.getElementById(id);

function cell(tag, text) {
  const node = document.createElement(tag);
  node.textContent = text;
  return node;
}

function table(cal) {
  const t = document.createElement("table");
  const head = document.createElement("tr");
  for (const h of ["block", "slice", "mean distance", "floor", "scale"]) head.append(cell("th", h));
  t.append(head);
  for (const b of cal.blocks) {
    const row = document.createElement("tr");
    row.append(cell("td", b.name), cell("td", `${b.start}–${b.stop}`),
      cell("td", b.mean_distance.toPrecision(3)), cell("td", b.floor ? b.floor.toPrecision(3) : "–"),
      cell("td", b.scale.toPrecision(3)));
    t.append(row);
  }
  return t;
}

async function show() {
  const view = $("calibration-view");
  const name = $("calibration-collection").value.trim() || "default";
  try {
    const response = await fetch(`/v1/collections/${encodeURIComponent(name)}/calibration`);
    const body = await response.json();
    if (!response.ok) throw new Error(`${body.detail} (${body.code})`);
    const parts = [];
    for (const cal of body.calibrations) {
      const state = cal.version === 0
        ? `default (scale 1: fewer than ${body.min_meshes} meshes measured)`
        : `version ${cal.version}, measured on ${cal.n_meshes} meshes, ${cal.frozen ? "frozen" : `recomputed as the collection grows (frozen at ${body.freeze_meshes})`}`;
      parts.push(cell("p", `${cal.kind}: ${state}`), table(cal));
    }
    view.replaceChildren(...parts);
  } catch (err) {
    view.replaceChildren(cell("p", String(err.message || err)));
  }
}

$("calibration-show").addEventListener("click", show);
$("calibration-collection").addEventListener("keydown", (e) => { if (e.key === "Enter") show(); });
show();
