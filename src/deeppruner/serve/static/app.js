// The deeppruner serve page: send a pair to POST /v1/predict, show the maps, the point
// cloud, timings, downloads and the server's notes on the pair.
"use strict";

const $ = (id) => document.getElementById(id);
const viewer = new PointViewer($("cloud"));
let objectUrls = [];

function setStatus(text, isError) {
  $("status").textContent = text;
  $("status").className = isError ? "error" : "";
}

function b64ToBytes(b64) {
  const bin = atob(b64);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

async function health() {
  try {
    const h = await (await fetch("/healthz")).json();
    $("health").textContent = `model ${h.model}, precision ${h.precision}, queue ${h.queue_length}`;
  } catch (e) { $("health").textContent = ""; }
}

async function predict(left, right, leftName) {
  const form = new FormData();
  form.append("left", left, leftName);
  form.append("right", right, "right.png");
  const params = new URLSearchParams();
  if ($("focal").value && $("baseline").value) {
    params.set("focal", $("focal").value);
    params.set("baseline", $("baseline").value);
  }
  for (const b of [$("run"), $("demo")]) b.disabled = true;
  showNotes([]);
  document.body.dataset.state = "running";
  setStatus("Computing…");
  const t0 = performance.now();
  try {
    const resp = await fetch("/v1/predict?" + params.toString(), { method: "POST", body: form });
    const body = await resp.json();
    if (!resp.ok) throw new Error(`${resp.status}: ${body.error || resp.statusText}`);
    show(body, left, (performance.now() - t0) / 1000);
    setStatus(`Done: ${body.width}x${body.height}, model ${body.model} (${body.precision}).`);
    document.body.dataset.state = "done";
  } catch (e) {
    setStatus("Error " + e.message, true);
    document.body.dataset.state = "error";
  } finally {
    for (const b of [$("run"), $("demo")]) b.disabled = false;
    health();
  }
}

// What the server did beyond predicting (a corrected vertical misalignment, a pair shrunk
// because its disparities reach too far), as predict's "note:" lines; text only, never HTML.
function showNotes(notes) {
  const list = $("notes");
  list.innerHTML = "";
  for (const n of notes) {
    const li = document.createElement("li");
    li.textContent = "Note: " + n;
    list.appendChild(li);
  }
  list.hidden = notes.length === 0;
}

function show(body, leftBlob, roundTrip) {
  showNotes(body.notes || []);
  for (const u of objectUrls) URL.revokeObjectURL(u);
  objectUrls = [URL.createObjectURL(leftBlob)];
  $("results").hidden = false;
  $("left-view").src = objectUrls[0];
  $("disparity").src = body.images.disparity;
  $("uncertainty").src = body.images.uncertainty;
  const t = body.timings;
  const rows = [["waiting in queue", t.queue_s], ["decoding", t.decode_s], ["inference", t.inference_s],
                ["writing outputs", t.encode_s], ["server total", t.total_s], ["round trip (browser)", roundTrip]];
  $("timings").innerHTML = rows.map(([k, v]) => `<tr><td>${k}</td><td>${v.toFixed(3)} s</td></tr>`).join("");
  const list = $("downloads");
  list.innerHTML = "";
  for (const f of body.downloads) {
    const url = URL.createObjectURL(new Blob([b64ToBytes(f.data)]));
    objectUrls.push(url);
    const a = document.createElement("a");
    a.href = url; a.download = f.name; a.textContent = f.name;
    const li = document.createElement("li");
    li.appendChild(a);
    list.appendChild(li);
  }
  const p = body.points;
  const xyz = new Float32Array(b64ToBytes(p.xyz).buffer);
  viewer.setPoints(xyz, b64ToBytes(p.rgb));
  const c = body.calibration;
  $("points-info").textContent = `${p.count} of ${p.total} points; focal ${c.focal} px, baseline ${c.baseline}` +
    (c.assumed ? " (assumed: give focal and baseline for metric depth, PLY and depth downloads)" : "");
}

$("form").addEventListener("submit", (e) => {
  e.preventDefault();
  const l = $("left").files[0], r = $("right").files[0];
  if (!l || !r) { setStatus("Pick a left and a right image first.", true); return; }
  predict(l, r, l.name);
});

$("demo").addEventListener("click", async () => {
  try {
    const [l, r] = await Promise.all(["/demo/left.png", "/demo/right.png"].map(async (u) => {
      const resp = await fetch(u);
      if (!resp.ok) throw new Error(`${u}: ${resp.status}`);
      return resp.blob();
    }));
    await predict(l, r, "demo_left.png");
  } catch (e) { setStatus("Error " + e.message, true); }
});

health();
