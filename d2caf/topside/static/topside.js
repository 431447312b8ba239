// d2caf topside page: draws the state the server pushes (WebSocket /api/events, or polling
// /api/state when that fails) on a Leaflet map in metres (L.CRS.Simple: lat = north, lng = east;
// zoom with the wheel, pan by dragging, "fit" shows the whole squad), and fills the tables.
// Clicking a vehicle opens its panel; clicking the map elsewhere opens the inject form; each task
// row has a cancel button. Writes carry the anti-CSRF token of this page's session
// (GET /api/session); a read-only page offers none. Leaflet is vendored in static/vendor/leaflet.
"use strict";

(() => {
  const STATES = ["open", "claimed", "active", "done", "failed", "abandoned", "cancelled"];
  const STATE_COLOURS = {
    open: "#1f77b4", claimed: "#ff7f0e", active: "#2ca02c", done: "#8c8c8c",
    failed: "#d62728", abandoned: "#9467bd", cancelled: "#3b3b3b",
  };
  const VEHICLE_COLOURS = ["#0b6e99", "#c2410c", "#7e22ce", "#15803d", "#b91c1c", "#a16207"];
  const TERMINAL = new Set(["done", "cancelled"]);
  const POLL_MS = 1000;
  const TRACK_SHADES = [0.12, 0.25, 0.45, 0.8]; // a track fades with age: oldest part first

  const $ = (id) => document.getElementById(id);
  let latest = null;
  let fitted = false; // the first data fits the view; after that the operator moves it
  let pick = null; // {east, north} of the open inject form
  let selected = null; // the vehicle whose panel is open
  let session = { token: "", writes: false }; // from GET /api/session
  const vehicleColour = new Map();

  // -- small helpers -------------------------------------------------------------------------
  function element(tag, attrs, text) {
    const item = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs || {})) item.setAttribute(key, value);
    if (text !== undefined) item.textContent = text;
    return item;
  }
  const escape = (text) => String(text).replace(/[&<>"']/g,
    (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
  const finite = (x) => typeof x === "number" && Number.isFinite(x);
  const round = (x) => (finite(x) ? Math.round(x) : "–");
  function duration(seconds) {
    if (!finite(seconds)) return "–";
    const s = Math.max(0, Math.round(seconds));
    const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), r = s % 60;
    return (h ? `${h}:${String(m).padStart(2, "0")}` : `${m}`) + `:${String(r).padStart(2, "0")}`;
  }
  function clockText(t) {
    if (!finite(t)) return "t = –";
    // wall-clock instances run on epoch seconds, the simulator from 0
    return t > 1e8 ? new Date(t * 1000).toISOString().replace("T", " ").slice(0, 19) + " UTC"
      : `t = ${duration(t)}`;
  }
  function setText(element, text) {
    const value = String(text);
    if (element.textContent !== value) element.textContent = value;
  }

  // -- the map: Leaflet on a metre grid --------------------------------------------------------
  const ll = (east, north) => L.latLng(north, east);
  const map = L.map("map", {
    crs: L.CRS.Simple, minZoom: -8, maxZoom: 5, zoomSnap: 0.25, zoomDelta: 0.5,
    wheelPxPerZoomLevel: 90, attributionControl: false, boxZoom: false,
  });
  map.setView(ll(0, 0), -2);
  const layers = {
    grid: L.layerGroup().addTo(map), area: L.layerGroup().addTo(map),
    tracks: L.layerGroup().addTo(map), tasks: L.layerGroup().addTo(map),
    contacts: L.layerGroup().addTo(map), stations: L.layerGroup().addTo(map),
    vehicles: L.layerGroup().addTo(map), pick: L.layerGroup().addTo(map),
  };
  const markers = { vehicles: new Map(), tasks: new Map(), stations: new Map(), contacts: new Map() };
  L.control.scale({ imperial: false, maxWidth: 160, position: "bottomleft" }).addTo(map);

  function control(position, build) {
    const Control = L.Control.extend({ onAdd: () => {
      const box = L.DomUtil.create("div", "leaflet-bar map-control");
      L.DomEvent.disableClickPropagation(box);
      build(box);
      return box;
    } });
    return new Control({ position }).addTo(map);
  }
  control("topright", (box) => {
    box.id = "north-arrow";
    box.title = "north is up";
    box.innerHTML = '<svg viewBox="0 0 20 30" width="20" height="30" aria-hidden="true">'
      + '<path d="M10 2 L16 22 L10 18 L4 22 Z"/><text x="10" y="30" text-anchor="middle">N</text></svg>';
  });
  control("topleft", (box) => {
    const button = element("a", { id: "fit", href: "#", role: "button", title: "fit to the squad" }, "⤢");
    button.addEventListener("click", (event) => { event.preventDefault(); fitToSquad(); });
    box.appendChild(button);
  });
  control("bottomright", (box) => {
    box.id = "cursor";
    box.textContent = "east –, north –";
  });
  // task trees, the waterspace layers (with Leaflet's layer control), areas drawn by drag
  const overlays = window.D2cafOverlays({ map, ll, colourOf, escape, duration, finite,
    STATE_COLOURS, redraw: () => { if (latest) render(latest); } });

  function squadBounds(s) {
    const points = [];
    if (s.area) points.push(ll(s.area.east_min_m, s.area.north_min_m), ll(s.area.east_max_m, s.area.north_max_m));
    for (const v of s.vehicles || []) if (finite(v.east_m)) points.push(ll(v.east_m, v.north_m));
    for (const st of s.stations || []) if (finite(st.east_m)) points.push(ll(st.east_m, st.north_m));
    for (const t of s.tasks || []) if (finite(t.east_m)) points.push(ll(t.east_m, t.north_m));
    return points.length ? L.latLngBounds(points) : null;
  }
  function fitToSquad() {
    const bounds = latest && squadBounds(latest);
    if (!bounds) return;
    const centre = bounds.getCenter(); // at least 100 m round the squad: room for the labels
    bounds.extend(ll(centre.lng - 100, centre.lat - 100)).extend(ll(centre.lng + 100, centre.lat + 100));
    map.fitBounds(bounds.pad(0.08), { animate: false });
  }

  // latitude and longitude of a point of the plane, by d2caf.geo's flat earth round the datum
  let datum = null;
  const RAD = Math.PI / 180;
  function toLatLon(east, north) {
    const r = datum.earth_radius_m;
    return [datum.lat_deg + north / r / RAD, datum.lon_deg + east / (r * Math.cos(datum.lat_deg * RAD)) / RAD];
  }
  function toPlane(lat, lon) {
    const r = datum.earth_radius_m;
    return [(lon - datum.lon_deg) * RAD * r * Math.cos(datum.lat_deg * RAD), (lat - datum.lat_deg) * RAD * r];
  }
  function degrees(value, positive, negative) {
    const whole = Math.floor(Math.abs(value) + 1e-9);
    const minutes = (Math.abs(value) - whole) * 60;
    const digits = Math.abs(minutes - Math.round(minutes)) > 1e-6 ? 2 : 0;
    const text = minutes.toFixed(digits).padStart(digits ? 5 : 2, "0"); // 00.20, 05
    return `${whole}°${text}′${value < 0 ? negative : positive}`;
  }

  function drawGrid() {
    layers.grid.clearLayers();
    const view = map.getBounds();
    const e0 = view.getWest(), e1 = view.getEast(), n0 = view.getSouth(), n1 = view.getNorth();
    const style = { className: "grid", interactive: false, weight: 1 };
    if (datum) { // a latitude and longitude grid, lines every round number of minutes
      const [lat0, lon0] = toLatLon(e0, n0), [lat1, lon1] = toLatLon(e1, n1);
      const span = Math.max(lat1 - lat0, lon1 - lon0) * 60;
      const steps = [0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60];
      const step = (steps.find((x) => span / x <= 10) || 120) / 60;
      for (let lat = Math.ceil(lat0 / step) * step; lat <= lat1; lat += step) {
        const north = toPlane(lat, lon0)[1];
        L.polyline([ll(e0, north), ll(e1, north)], style).addTo(layers.grid);
        L.marker(ll(e0, north), { interactive: false, keyboard: false, icon: L.divIcon({
          className: "grid-label", html: `<span>${degrees(lat, "N", "S")}</span>`, iconSize: null }) })
          .addTo(layers.grid);
      }
      for (let lon = Math.ceil(lon0 / step) * step; lon <= lon1; lon += step) {
        const east = toPlane(lat0, lon)[0];
        L.polyline([ll(east, n0), ll(east, n1)], style).addTo(layers.grid);
        L.marker(ll(east, n1), { interactive: false, keyboard: false, icon: L.divIcon({
          className: "grid-label top", html: `<span>${degrees(lon, "E", "W")}</span>`, iconSize: null }) })
          .addTo(layers.grid);
      }
      $("map").dataset.grid = `${Math.round(step * 60 * 100) / 100}′`;
      return;
    }
    const span = Math.max(e1 - e0, n1 - n0);
    const steps = [1, 2, 5, 10, 20, 50, 100, 200, 250, 500, 1000, 2000, 5000, 10000, 20000, 50000];
    const step = steps.find((x) => span / x <= 12) || 100000;
    for (let e = Math.ceil(e0 / step) * step; e <= e1; e += step) {
      L.polyline([ll(e, n0), ll(e, n1)], style).addTo(layers.grid);
    }
    for (let n = Math.ceil(n0 / step) * step; n <= n1; n += step) {
      L.polyline([ll(e0, n), ll(e1, n)], style).addTo(layers.grid);
    }
    $("map").dataset.grid = `${step} m`;
  }
  map.on("zoomend moveend resize", drawGrid);
  map.on("mousemove", (event) => {
    const east = event.latlng.lng, north = event.latlng.lat;
    let text = `east ${Math.round(east)} m, north ${Math.round(north)} m`;
    if (datum) {
      const [lat, lon] = toLatLon(east, north);
      text += ` · ${lat.toFixed(5)}°, ${lon.toFixed(5)}°`;
    }
    setText($("cursor"), text);
  });

  // a marker kept between renders (a click or a drag is never lost to a redraw)
  function place(kind, key, where, html, className, onClick, zIndex) {
    let marker = markers[kind].get(key);
    if (!marker) {
      marker = L.marker(where, { keyboard: false, zIndexOffset: zIndex || 0, interactive: !!onClick,
        icon: L.divIcon({ className, html, iconSize: null }) });
      marker.html = html;
      if (onClick) marker.on("click", onClick);
      marker.addTo(layers[kind]);
      markers[kind].set(key, marker);
    } else {
      marker.setLatLng(where);
      if (marker.html !== html) {
        marker.html = html;
        marker.setIcon(L.divIcon({ className, html, iconSize: null }));
      }
    }
    marker.seen = true;
    return marker;
  }
  function sweep(kind) {
    for (const [key, marker] of markers[kind]) {
      if (!marker.seen) { marker.remove(); markers[kind].delete(key); } else marker.seen = false;
    }
  }

  function drawArea(s) {
    layers.area.clearLayers();
    const a = s.area;
    if (!a) return;
    const rectangle = L.rectangle([ll(a.east_min_m, a.north_min_m), ll(a.east_max_m, a.north_max_m)],
      { className: "area", interactive: false, fill: false, weight: 2, dashArray: "6 4" });
    rectangle.addTo(layers.area);
    rectangle.getElement().id = "area";
  }

  function corners(t) {
    // length along orientation_deg (clockwise from north), width across it
    const th = ((t.area.orientation_deg || 0) * Math.PI) / 180;
    const l = [Math.sin(th) * t.area.length_m / 2, Math.cos(th) * t.area.length_m / 2];
    const w = [Math.cos(th) * t.area.width_m / 2, -Math.sin(th) * t.area.width_m / 2];
    return [[1, 1], [1, -1], [-1, -1], [-1, 1]]
      .map(([a, b]) => ll(t.east_m + a * l[0] + b * w[0], t.north_m + a * l[1] + b * w[1]));
  }

  function drawTasks(s) {
    // (area tasks are redrawn with the area; point tasks are markers kept between renders)
    // tasks at one point: their labels stacked, not printed over each other
    const stacked = new Map();
    for (const t of s.tasks || []) {
      if (!finite(t.east_m) || !finite(t.north_m)) continue;
      const colour = STATE_COLOURS[t.state] || "#000";
      const title = `${t.task_type} ${t.id}: ${t.state}`;
      const chosen = overlays.chosen() === t.id;
      if (t.area) {
        // a composite task (a clearance): its area dashed, unfilled; its boxes outlined by state
        const shape = L.polygon(corners(t), { className: `task area state-${t.state}`
          + (chosen ? " chosen" : ""), color: colour, weight: chosen ? 5 : t.composite ? 6 : 2,
        opacity: t.composite && !chosen ? 0.45 : 1, dashArray: t.composite ? "12 6" : null,
        fillOpacity: t.composite ? 0 : 0.08, interactive: false });
        shape.addTo(layers.area);
        const path = shape.getElement();
        path.dataset.taskId = t.id; path.dataset.state = t.state; path.dataset.type = t.task_type;
        path.dataset.composite = t.composite ? "yes" : "no";
        path.dataset.chosen = chosen ? "yes" : "no";
        if (t.parent) path.dataset.parent = t.parent;
        continue;
      }
      const spot = `${Math.round(t.east_m / 5)},${Math.round(t.north_m / 5)}`;
      const row = stacked.get(spot) || 0;
      stacked.set(spot, row + 1);
      // a ring, wider than a vehicle's icon: an active task is seen round the vehicle on it
      const html = `<span class="task point" data-task-id="${escape(t.id)}" data-state="${t.state}"`
        + ` data-type="${escape(t.task_type)}" data-chosen="${chosen ? "yes" : "no"}"`
        + ` style="--swatch:${colour}" title="${escape(title)}"></span>`
        + `<span class="map-label task-label" style="top:${row * 15 - 7}px">${escape(t.id)}</span>`;
      place("tasks", t.id, ll(t.east_m, t.north_m), html, "task-icon", null, -100);
    }
    sweep("tasks");
  }

  function colourOf(name) {
    if (!vehicleColour.has(name)) {
      vehicleColour.set(name, VEHICLE_COLOURS[vehicleColour.size % VEHICLE_COLOURS.length]);
    }
    return vehicleColour.get(name);
  }

  function drawTrack(v, colour) {
    const points = (v.track || []).map(([e, n]) => ll(e, n));
    if (points.length < 2) return;
    const parts = TRACK_SHADES.length;
    const size = Math.ceil((points.length - 1) / parts);
    for (let i = 0; i < parts; i += 1) {
      const piece = points.slice(i * size, (i + 1) * size + 1);
      if (piece.length < 2) continue;
      const line = L.polyline(piece, { className: "track", color: colour, weight: 2,
        opacity: TRACK_SHADES[i], interactive: false });
      line.addTo(layers.tracks);
      if (i === 0) line.getElement().dataset.track = v.name;
    }
  }

  function drawVehicles(s, seen) {
    layers.tracks.clearLayers();
    for (const v of s.vehicles || []) {
      if (!finite(v.east_m) || !finite(v.north_m)) continue;
      const colour = colourOf(v.name);
      drawTrack(v, colour);
      const heard = seen.get(v.id);
      const liveness = (heard && heard.liveness) || v.liveness || "unknown";
      const heading = finite(v.heading_deg) ? Math.round(v.heading_deg) : 0;
      const html = `<span class="vehicle" data-vehicle="${escape(v.name)}" data-liveness="${liveness}"`
        + ` data-selected="${selected === v.name ? "yes" : "no"}" style="--colour:${colour}"`
        + ` title="${escape(v.name)} (${liveness})">`
        + `<svg viewBox="-10 -10 20 20" width="20" height="20" style="transform:rotate(${heading}deg)">`
        + '<path d="M0,-9 L6,7 L0,3 L-6,7 Z"/></svg></span>'
        + `<span class="map-label vehicle-label">${escape(v.name)}</span>`;
      place("vehicles", v.name, ll(v.east_m, v.north_m), html, "vehicle-icon",
        () => select(v.name), 1000);
    }
    sweep("vehicles");
  }

  function drawStations(s) {
    for (const st of s.stations || []) {
      const html = `<span class="station" data-station="${escape(st.name)}" title="${escape(st.name)}"></span>`
        + `<span class="map-label">${escape(st.name)}</span>`;
      place("stations", st.name, ll(st.east_m, st.north_m), html, "station-icon", null, 500);
    }
    sweep("stations");
  }

  function drawContacts(s) {
    for (const c of s.contacts || []) {
      const html = `<span class="contact" data-contact="${escape(c.id)}" title="contact ${escape(c.id)}">✕</span>`;
      place("contacts", String(c.id), ll(c.east_m, c.north_m), html, "contact-icon", null, 0);
    }
    sweep("contacts");
  }

  function drawPick() {
    layers.pick.clearLayers();
    if (!pick) return;
    const ring = L.circleMarker(ll(pick.east, pick.north), { radius: 9, className: "pick",
      color: "#000", weight: 1.5, dashArray: "3 2", fill: false, interactive: false });
    ring.addTo(layers.pick);
    ring.getElement().id = "pick";
    const c = corners4();
    if ($("inject-area").hidden || !c.ok) return;
    // the area the form would inject, as its corners stand
    const area = L.rectangle([ll(c.e0, c.n0), ll(c.e1, c.n1)], { className: "pick-area",
      color: "#17324d", weight: 1.5, dashArray: "5 3", fillOpacity: 0.05, interactive: false });
    area.addTo(layers.pick);
    area.getElement().id = "pick-area";
  }

  let backdrop = null; // the background image, as pMarineViewer draws one, under everything
  function drawBackground(s) {
    const b = s.background;
    const key = b ? `${b.url} ${b.east_min_m} ${b.north_min_m} ${b.east_max_m} ${b.north_max_m}` : "";
    if (backdrop && backdrop.key === key) return;
    if (backdrop) backdrop.remove();
    backdrop = null;
    if (!b) return;
    backdrop = L.imageOverlay(b.url, [ll(b.east_min_m, b.north_min_m), ll(b.east_max_m, b.north_max_m)],
      { className: "background", interactive: false, opacity: 0.85 }).addTo(map);
    backdrop.key = key;
    backdrop.bringToBack();
  }

  function drawMap(s, seen) {
    drawBackground(s);
    const had = datum;
    datum = s.datum && finite(s.datum.lat_deg) ? s.datum : null;
    if (Boolean(had) !== Boolean(datum)) drawGrid();
    if (!fitted && squadBounds(s)) { fitToSquad(); fitted = true; }
    drawArea(s);
    overlays.draw(s, namesOf(s));
    drawTasks(s);
    drawContacts(s);
    drawStations(s);
    drawVehicles(s, seen);
    drawPick();
  }

  // -- the selected vehicle's panel ----------------------------------------------------------
  function select(name) {
    selected = name;
    if (latest) render(latest);
  }
  function renderPanel(s, seen) {
    const panel = $("vehicle-panel");
    const v = (s.vehicles || []).find((x) => x.name === selected);
    panel.hidden = !v;
    if (!v) return;
    const heard = seen.get(v.id) || {};
    const liveness = heard.liveness || v.liveness || "unknown";
    panel.dataset.vehicle = v.name;
    panel.dataset.liveness = liveness;
    setText($("panel-name"), v.name);
    setText($("panel-liveness"), liveness);
    setText($("panel-speed"), finite(v.speed_mps) ? `${v.speed_mps.toFixed(1)} m/s` : "–");
    setText($("panel-depth"), finite(v.depth_m) ? `${v.depth_m.toFixed(1)} m` : "–");
    setText($("panel-heading"), finite(v.heading_deg) ? `${Math.round(v.heading_deg)}°` : "–");
    setText($("panel-energy"), energyText(v, heard));
    setText($("panel-task"), taskText(v, heard));
    setText($("panel-position"), `east ${round(v.east_m)} m, north ${round(v.north_m)} m`);
    setText($("panel-age"), finite(heard.age_s) ? `${duration(heard.age_s)} ago` : "never heard");
    const link = $("panel-link");
    setText(link, linkText(heard.link, namesOf(s)));
    link.dataset.framesLost = heard.link ? heard.link.frames_lost : "";
    link.dataset.framesHeard = heard.link ? heard.link.frames_heard : "";
    setText($("panel-water"), overlays.waterOf(s, v.id));
    setText($("panel-adapter"), v.adapter ? `${v.adapter}${v.d2caf ? ` (d2caf ${v.d2caf})` : ""}` : "–");
  }
  // the link to a member: its frames lost (gaps in the frame counters of the instance that
  // sends them, a gateway's for its detached vehicle) and when its last frame came
  function lostText(link) {
    if (!link) return "–";
    const sent = link.frames_heard + link.frames_lost;
    const pct = sent ? ` (${Math.round((100 * link.frames_lost) / sent)} %)` : "";
    return `${link.frames_lost}/${sent}${pct}`;
  }
  function lastFrameText(link, names) {
    if (!link) return "–";
    const age = finite(link.frame_age_s) ? `${duration(link.frame_age_s)} ago` : "–";
    return link.via === null || link.via === undefined ? age : `${age} via ${nameOf(names, link.via)}`;
  }
  function linkText(link, names) {
    if (!link) return "no frame heard";
    return `${lostText(link)} frames lost, last one ${lastFrameText(link, names)}`;
  }
  function energyText(v, heard) {
    if (finite(heard.energy_pct)) return `${Math.round(heard.energy_pct)} %`;
    return finite(v.energy_wh) ? `${Math.round(v.energy_wh)} Wh` : "–";
  }
  function taskText(v, heard) {
    const reported = heard.current_task && heard.current_task.task_id;
    if (reported) {
      return `${reported.creator}/${reported.sequence}, ${round(heard.current_task.progress_pct)} %`;
    }
    return v.task || "none";
  }

  // -- tables: rows are kept and updated in place (a click is never lost to a redraw) ----------
  function syncRows(tbody, items, key, cells, decorate) {
    const rows = new Map([...tbody.rows].map((row) => [row.dataset.key, row]));
    const seen = new Set();
    let cursor = tbody.firstElementChild;
    for (const item of items) {
      const id = String(item[key]);
      seen.add(id);
      let row = rows.get(id);
      const values = cells(item);
      if (!row) {
        row = tbody.insertRow();
        row.dataset.key = id;
        for (let i = 0; i < values.length; i += 1) row.insertCell();
      }
      values.forEach((value, i) => {
        if (value instanceof Node) {
          if (!row.cells[i].firstChild) row.cells[i].appendChild(value);
        } else setText(row.cells[i], value);
      });
      decorate(row, item);
      if (row === cursor) cursor = cursor.nextElementSibling;
      else tbody.insertBefore(row, cursor); // the order of items; a row in place is not moved
    }
    for (const [id, row] of rows) if (!seen.has(id)) row.remove();
  }

  function cancelButton() {
    const button = document.createElement("button");
    button.type = "button";
    button.className = "cancel";
    button.textContent = "Cancel";
    return button;
  }

  // names everywhere: a collaborator or a task's vehicle by its name when the map knows it
  function namesOf(s) {
    const names = new Map();
    for (const v of s.vehicles || []) if (v.id !== undefined) names.set(v.id, v.name);
    for (const st of s.stations || []) if (st.id !== undefined) names.set(st.id, st.name);
    return names;
  }
  const nameOf = (names, id) => (id === null || id === undefined ? "–"
    : names.has(id) ? `${names.get(id)} (${id})` : String(id));

  function renderTasks(s, seen, names) {
    // a running task's progress is what its vehicle last reported, if newer than the task's
    const reported = new Map();
    for (const c of seen.values()) {
      const id = c.current_task && c.current_task.task_id;
      if (id) reported.set(`${id.creator}/${id.sequence}`, c.current_task.progress_pct);
    }
    const tasks = [...(s.tasks || [])].reverse(); // newest first
    syncRows($("tasks").tBodies[0], tasks, "id", (t) => {
      const progress = !TERMINAL.has(t.state) && finite(reported.get(t.id))
        ? Math.max(reported.get(t.id), t.progress_pct || 0) : t.progress_pct;
      return [t.id, t.task_type, t.state, nameOf(names, t.vehicle),
        finite(progress) ? `${Math.round(progress)} %` : "–",
        t.priority, `${round(t.east_m)}, ${round(t.north_m)}`, cancelButton()];
    }, (row, t) => {
      row.dataset.taskId = t.id;
      row.dataset.state = t.state;
      const cell = row.cells[2];
      cell.className = "state";
      cell.style.setProperty("--swatch", STATE_COLOURS[t.state] || "#000");
      const button = row.cells[7].firstChild;
      button.dataset.cancel = t.id;
      button.disabled = TERMINAL.has(t.state) || !session.writes;
    });
  }

  function renderVehicles(s, seen) {
    // every vehicle on the map, a gateway's detached one too (it is no collaborator of its own)
    syncRows($("vehicles").tBodies[0], s.vehicles || [], "name", (v) => {
      const heard = seen.get(v.id) || {};
      return [v.name, heard.liveness || v.liveness || "–",
        finite(heard.age_s) ? `${duration(heard.age_s)} ago` : "–",
        finite(v.speed_mps) ? `${v.speed_mps.toFixed(1)} m/s` : "–", energyText(v, heard),
        taskText(v, heard)];
    }, (row, v) => {
      const heard = seen.get(v.id) || {};
      row.dataset.vehicle = v.name;
      row.dataset.liveness = heard.liveness || v.liveness || "unknown";
      row.dataset.selected = selected === v.name ? "yes" : "no";
    });
  }

  function renderCollaborators(s, names) {
    syncRows($("collaborators").tBodies[0], s.collaborators || [], "id", (c) => {
      const id = c.current_task && c.current_task.task_id;
      const task = id ? `${id.creator}/${id.sequence} ${round(c.current_task.progress_pct)} %` : "–";
      return [nameOf(names, c.id), c.liveness, `${duration(c.age_s)} ago`, c.messages_heard,
        lastFrameText(c.link, names), lostText(c.link),
        finite(c.energy_pct) ? `${Math.round(c.energy_pct)} %` : "–", task];
    }, (row, c) => {
      row.dataset.collaborator = c.id;
      row.dataset.liveness = c.liveness;
      row.dataset.framesLost = c.link ? c.link.frames_lost : "";
    });
  }

  function renderTimeline(s, names) {
    // the latest changes of tasks, newest first: when, which task, from what to what, on whom
    const entries = (s.timeline || []).map((e) => ({ ...e, key: `${e.time_s} ${e.task} ${e.to}` }));
    syncRows($("timeline").tBodies[0], entries, "key", (e) => [
      clockText(e.time_s).replace("t = ", ""), `${e.task} ${e.task_type || ""}`.trim(),
      `${e.from || "new"} → ${e.to}`, nameOf(names, e.vehicle), e.cause || "",
    ], (row, e) => {
      row.dataset.task = e.task;
      row.dataset.to = e.to;
      row.cells[2].className = "state";
      row.cells[2].style.setProperty("--swatch", STATE_COLOURS[e.to] || "#000");
    });
  }

  function renderLinks(s) {
    const links = Object.entries(s.links || {}).map(([name, l]) => ({ name, ...l }));
    syncRows($("links").tBodies[0], links, "name", (l) => {
      const refused = Object.values(l.frames_refused || {}).reduce((a, b) => a + b, 0);
      return [l.name, l.frames_sent, l.bytes_sent,
        finite(l.bytes_sent_per_minute) ? l.bytes_sent_per_minute.toFixed(1) : "–",
        l.frames_received, l.frames_lost, refused];
    }, (row, l) => { row.dataset.stream = l.name; });
  }

  function renderLegend() {
    const legend = $("legend");
    for (const name of STATES) {
      const item = document.createElement("span");
      item.dataset.legend = name;
      item.style.setProperty("--swatch", STATE_COLOURS[name]);
      item.textContent = name;
      legend.appendChild(item);
    }
    const extra = [["vehicle ▲ and its fading track", "vehicle"], ["stale: dashed ring", "stale"],
      ["lost: greyed, ✕", "lost"], ["station ■", "station"], ["contact ✕", "contact"],
      ["clearance: wide dashed band", "composite"], ["reservation: its holder's colour", "reservation"],
      ["no-go zone: red, dotted", "no-go"]];
    for (const [text, key] of extra) {
      const item = document.createElement("span");
      item.dataset.legend = key;
      item.style.setProperty("--swatch", "transparent");
      item.textContent = text;
      legend.appendChild(item);
    }
  }

  function renderForm(s) {
    const select = $("inject-type");
    if (select.options.length || !(s.task_types || []).length) return;
    for (const t of s.task_types) {
      const option = new Option(t.name, t.name);
      option.dataset.geometry = t.geometry;
      select.add(option);
    }
    const point = s.task_types.find((t) => t.geometry === "point");
    if (point) select.value = point.name;
    typeFields();
  }

  function render(s) {
    latest = s;
    const status = s.status || {};
    setText($("instance-name"), status.name ? `d2caf topside: ${status.name}` : "d2caf topside");
    const sim = s.simulation ? ` · simulation ${s.simulation.scenario} at ${s.simulation.pace}x`
      + (s.simulation.running ? "" : " (ended)") : "";
    setText($("instance-info"), `instance ${status.id ?? "?"} · ${status.topside ? "topside" : "onboard"}`
      + ` · squad of ${status.squad_size ?? "?"}${sim}`);
    setText($("clock"), clockText(s.time_s));
    document.body.dataset.time = s.time_s;
    const seen = new Map((s.collaborators || []).map((c) => [c.id, c]));
    const names = namesOf(s);
    drawMap(s, seen);
    renderPanel(s, seen);
    renderVehicles(s, seen);
    renderTasks(s, seen, names);
    overlays.render(s, names);
    renderCollaborators(s, names);
    renderLinks(s);
    renderTimeline(s, names);
    renderForm(s);
  }

  // -- the operator's actions ----------------------------------------------------------------
  async function startSession() {
    try {
      const response = await fetch("/api/session", { cache: "no-store" });
      if (response.ok) session = await response.json();
    } catch (_) {
      session = { token: "", writes: false };
    }
    document.body.dataset.writes = session.writes ? "yes" : "no";
    setText($("map-hint"), session.writes ? "Click on the map to inject a task there."
      : "This page is read-only: inject and cancel are off (see docs/running-a-squad.md).");
  }
  async function post(url, body, again = true) {
    const response = await fetch(url, { method: "POST",
      headers: { "Content-Type": "application/json", "X-D2caf-Token": session.token },
      body: body === undefined ? "{}" : JSON.stringify(body) });
    let data = {};
    try { data = await response.json(); } catch (_) { data = { error: response.statusText }; }
    if (response.status === 403 && again && String(data.error).startsWith("X-D2caf-Token")) {
      await startSession(); // the server restarted: a new session, and one more try
      return post(url, body, false);
    }
    return { ok: response.ok, data };
  }
  function say(element, text, ok) {
    element.textContent = text;
    element.classList.toggle("ok", ok);
  }

  const AREA_HALF_M = 100; // an area's first guess: 200 x 200 m round the point clicked
  const CORNERS = ["east-min", "north-min", "east-max", "north-max"];
  function typeFields() {
    const type = ((latest && latest.task_types) || []).find((t) => t.name === $("inject-type").value);
    $("inject-area").hidden = !type || type.geometry !== "area";
    $("inject-parameter-field").hidden = !type || !type.parameter;
    if (type && type.parameter) {
      setText($("inject-parameter-name"), type.parameter + (type.parameter_unit ? ` (${type.parameter_unit})` : ""));
    }
  }
  function setCorners(box) {
    const values = [box.east_min_m, box.north_min_m, box.east_max_m, box.north_max_m];
    CORNERS.forEach((name, i) => { $(`inject-${name}`).value = Math.round(values[i]); });
  }
  function corners4() {
    const [e0, n0, e1, n1] = CORNERS.map((name) => Number($(`inject-${name}`).value));
    return { e0, n0, e1, n1, ok: [e0, n0, e1, n1].every(Number.isFinite) && e1 > e0 && n1 > n0 };
  }

  function openForm(east, north) {
    pick = { east, north };
    $("inject-east").value = east.toFixed(1);
    $("inject-north").value = north.toFixed(1);
    setText($("inject-position"), `east ${Math.round(east)} m, north ${Math.round(north)} m`);
    setCorners({ east_min_m: east - AREA_HALF_M, north_min_m: north - AREA_HALF_M,
      east_max_m: east + AREA_HALF_M, north_max_m: north + AREA_HALF_M });
    say($("inject-message"), "", false);
    $("inject-form").hidden = false;
    drawPick();
  }

  function closeForm() {
    overlays.stopDrawing();
    pick = null;
    $("inject-form").hidden = true;
    layers.pick.clearLayers();
  }

  async function inject(event) {
    event.preventDefault();
    const option = $("inject-type").selectedOptions[0];
    const body = {
      task_type: $("inject-type").value,
      east_m: Number($("inject-east").value),
      north_m: Number($("inject-north").value),
      priority: Number($("inject-priority").value),
    };
    if (option && option.dataset.geometry === "area") {
      // the area by its corners (typed, or drawn on the map): its centre, east and north sides
      const c = corners4();
      if (!c.ok) {
        say($("inject-message"), "area: give its corners, east and north minimum below maximum", false);
        return;
      }
      body.east_m = (c.e0 + c.e1) / 2;
      body.north_m = (c.n0 + c.n1) / 2;
      body.area = { width_m: c.e1 - c.e0, length_m: c.n1 - c.n0, orientation_deg: 0 };
    }
    const parameter = $("inject-parameter").value.trim();
    if (!$("inject-parameter-field").hidden && parameter !== "") body.parameter = Number(parameter);
    const { ok, data } = await post("/api/tasks", body);
    if (ok) {
      say($("inject-message"), `task ${data.id} (${data.task_type}) injected`, true);
      $("inject-form").dataset.injected = data.id;
      pick = null;
      layers.pick.clearLayers();
      refresh();
    } else {
      say($("inject-message"), data.error || "refused", false);
    }
  }

  async function cancel(taskId) {
    const [creator, sequence] = taskId.split("/");
    const { ok, data } = await post(`/api/tasks/${creator}/${sequence}/cancel`);
    say($("action-message"), ok ? `task ${taskId} cancelled` : (data.error || "refused"), ok);
    refresh();
  }

  // -- live updates: a WebSocket, or polling while it is down --------------------------------
  let pollTimer = null;
  function connection(stateName, text) {
    const element = $("connection");
    element.dataset.state = stateName;
    setText(element, text);
  }
  async function refresh() {
    try {
      const response = await fetch("/api/state", { cache: "no-store" });
      if (response.ok) render(await response.json());
    } catch (_) {
      connection("offline", "offline");
    }
  }
  function startPolling() {
    if (pollTimer === null) pollTimer = setInterval(refresh, POLL_MS);
  }
  function stopPolling() {
    if (pollTimer !== null) clearInterval(pollTimer);
    pollTimer = null;
  }
  function connect() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    let socket;
    try {
      socket = new WebSocket(`${scheme}://${location.host}/api/events`);
    } catch (_) {
      startPolling();
      return;
    }
    socket.onopen = () => { stopPolling(); connection("live", "live"); };
    socket.onmessage = (message) => {
      const data = JSON.parse(message.data);
      if (data.type === "state") render(data.state);
    };
    socket.onclose = () => {
      connection("polling", "polling");
      startPolling();
      setTimeout(connect, 5000);
    };
  }

  // -- wiring ----------------------------------------------------------------------------------
  for (let p = 0; p <= 7; p += 1) $("inject-priority").add(new Option(String(p), String(p)));
  $("inject-priority").value = "3";
  renderLegend();
  map.on("click", (event) => {
    if (!latest || !session.writes || overlays.drawing() || overlays.swallowsClick()) return;
    openForm(event.latlng.lng, event.latlng.lat);
  });
  $("panel-close").addEventListener("click", () => select(null));
  $("vehicles").tBodies[0].addEventListener("click", (event) => {
    const row = event.target.closest("tr[data-vehicle]");
    if (row) select(row.dataset.vehicle);
  });
  $("inject-type").addEventListener("change", () => { typeFields(); drawPick(); });
  $("inject-draw").addEventListener("click", () => {
    say($("inject-message"), "Drag a rectangle on the map: the area's corners.", true);
    overlays.startDrawing((box) => {
      setCorners(box);
      drawPick();
      const c = corners4();
      setText($("inject-position"), `east ${Math.round((c.e0 + c.e1) / 2)} m, north ${Math.round((c.n0 + c.n1) / 2)} m`);
      say($("inject-message"), `area drawn: ${Math.round(c.e1 - c.e0)} x ${Math.round(c.n1 - c.n0)} m`, true);
    });
  });
  for (const name of CORNERS) $(`inject-${name}`).addEventListener("change", () => {
    const c = corners4();
    if (c.ok) setText($("inject-position"), `east ${Math.round((c.e0 + c.e1) / 2)} m, north ${Math.round((c.n0 + c.n1) / 2)} m`);
    drawPick();
  });
  $("inject-form").addEventListener("submit", inject);
  $("inject-close").addEventListener("click", closeForm);
  $("tasks").tBodies[0].addEventListener("click", (event) => {
    const button = event.target.closest("button[data-cancel]");
    if (button && !button.disabled) cancel(button.dataset.cancel);
  });
  window.addEventListener("resize", () => map.invalidateSize());
  // for tests and the console: the map, and where a point of the plane is on the screen
  window.d2caf = {
    map,
    toScreen: (east, north) => {
      const point = map.latLngToContainerPoint(ll(east, north));
      const box = $("map").getBoundingClientRect();
      return { x: box.left + point.x, y: box.top + point.y };
    },
    select,
    overlays,
  };
  startSession().finally(() => {
    refresh();
    connect();
  });
})();
