// d2caf topside page, part two: the task trees (a collapsible tree in the tasks panel, from the
// server's "task_tree": a composite task's state and progress are the ones its TaskManager
// derives from its children), the waterspace on the map (live reservations in their holder's
// colour, no-go zones, each a layer of Leaflet's layer control) and its table, and drawing an
// area on the map by drag for the inject form. topside.js calls D2cafOverlays(context) once.
"use strict";

window.D2cafOverlays = (ctx) => {
  const { map, ll, colourOf, escape, duration, finite, STATE_COLOURS } = ctx;
  const $ = (id) => document.getElementById(id);
  const ALL_DEPTHS_M = 11000;

  // -- the waterspace layers ------------------------------------------------------------------
  const reservations = L.layerGroup().addTo(map);
  const noGo = L.layerGroup().addTo(map);
  // the layer control, on the map while the instance manages waterspace
  const toggles = L.control.layers(null, { "reservations": reservations, "no-go zones": noGo },
    { collapsed: false, position: "topright" });
  let toggling = false;
  const shapes = { reservations: new Map(), noGo: new Map() };

  function band(top, bottom) {
    if (!finite(top) || !finite(bottom)) return "–";
    return top <= 0 && bottom >= ALL_DEPTHS_M ? "all depths" : `${Math.round(top)}–${Math.round(bottom)} m deep`;
  }
  function holderName(names, id) {
    return names.has(id) ? names.get(id) : `vehicle ${id}`;
  }
  function reservationText(r, names) {
    const lifetime = r.expires_in_s === null ? "held here" : `expires in ${duration(r.expires_in_s)}`;
    return `${holderName(names, r.vehicle)} holds ${r.task_id}: ${band(r.top_m, r.bottom_m)},`
      + ` window ends in ${duration(r.ends_in_s)}, ${lifetime}`;
  }
  // a rectangle kept between renders (its tooltip stays open under the cursor)
  function keep(kind, group, key, bounds, style, tooltip, data) {
    let shape = shapes[kind].get(key);
    if (!shape) {
      shape = L.rectangle(bounds, style).addTo(group);
      shape.bindTooltip("", { sticky: true });
      shapes[kind].set(key, shape);
    } else {
      shape.setBounds(bounds);
      shape.setStyle(style);
    }
    shape.setTooltipContent(tooltip);
    shape.data = data;
    shape.seen = true;
    return shape;
  }
  function mark(shape) { // the data attributes on the SVG path while the layer is shown
    const path = shape.getElement && shape.getElement();
    if (path) for (const [name, value] of Object.entries(shape.data)) path.dataset[name] = value;
  }
  function sweep(kind) {
    for (const [key, shape] of shapes[kind]) {
      if (!shape.seen) { shape.remove(); shapes[kind].delete(key); } else shape.seen = false;
    }
  }
  function boxOf(z) { return [ll(z.east_min_m, z.north_min_m), ll(z.east_max_m, z.north_max_m)]; }

  function drawWaterspace(s, names) {
    const w = s.waterspace || {};
    if (Boolean(w.managed) !== toggling) {
      toggling = Boolean(w.managed);
      if (toggling) toggles.addTo(map); else toggles.remove();
    }
    for (const r of w.reservations || []) {
      const name = holderName(names, r.vehicle);
      const colour = colourOf(name);
      keep("reservations", reservations, `${r.vehicle} ${r.task_id}`, boxOf(r),
        { className: "reservation", color: colour, weight: 1.5, fillColor: colour, fillOpacity: 0.14 },
        escape(reservationText(r, names)),
        { vehicle: name, taskId: r.task_id, band: band(r.top_m, r.bottom_m) });
    }
    sweep("reservations");
    for (const z of w.no_go || []) {
      keep("noGo", noGo, z.name, boxOf(z),
        { className: "no-go", color: "#c00018", weight: 2, dashArray: "2 4", fillColor: "#c00018",
          fillOpacity: 0.1 },
        escape(`no-go zone ${z.name}: ${band(z.top_m, z.bottom_m)}`), { zone: z.name });
    }
    sweep("noGo");
    for (const kind of ["reservations", "noGo"]) for (const shape of shapes[kind].values()) mark(shape);
  }
  map.on("overlayadd", () => { for (const k of ["reservations", "noGo"]) for (const x of shapes[k].values()) mark(x); });

  function renderWaterspace(s, names) {
    const w = s.waterspace || {};
    const section = $("waterspace");
    section.hidden = !w.managed;
    if (!w.managed) return;
    const body = $("reservations").tBodies[0];
    const rows = new Map([...body.rows].map((row) => [row.dataset.key, row]));
    const seen = new Set();
    for (const r of w.reservations || []) {
      const key = `${r.vehicle} ${r.task_id}`;
      seen.add(key);
      let row = rows.get(key);
      if (!row) {
        row = body.insertRow();
        row.dataset.key = key;
        for (let i = 0; i < 5; i += 1) row.insertCell();
      }
      row.dataset.vehicle = holderName(names, r.vehicle);
      row.dataset.taskId = r.task_id;
      const cells = [holderName(names, r.vehicle), r.task_id, band(r.top_m, r.bottom_m),
        duration(r.ends_in_s), r.expires_in_s === null ? "held here" : duration(r.expires_in_s)];
      cells.forEach((text, i) => { if (row.cells[i].textContent !== text) row.cells[i].textContent = text; });
      row.cells[0].style.color = colourOf(holderName(names, r.vehicle));
    }
    for (const [key, row] of rows) if (!seen.has(key)) row.remove();
    const conflicts = (w.conflicts || []).map((c) => `${holderName(names, c.keeps.vehicle)} (${c.keeps.task_id})`
      + ` keeps the water ${holderName(names, c.yields.vehicle)} (${c.yields.task_id}) also holds`);
    const text = conflicts.length ? `Double reservations: ${conflicts.join("; ")}.` : "No double reservation.";
    if ($("conflicts").textContent !== text) $("conflicts").textContent = text;
    $("conflicts").dataset.count = conflicts.length;
    const c = w.counts || {};
    const counts = `made ${c.made ?? 0}, renewed ${c.renewed ?? 0}, released ${c.released ?? 0},`
      + ` expired ${c.expired ?? 0}, starts refused ${c.blocked ?? 0}`
      + (w.enabled ? "" : " (reservations off: no-go zones only)");
    if ($("waterspace-counts").textContent !== counts) $("waterspace-counts").textContent = counts;
  }

  // what the selected vehicle's panel says of its water
  function waterOf(s, vehicleId) {
    const held = ((s.waterspace || {}).reservations || []).filter((r) => r.vehicle === vehicleId);
    if (!held.length) return "none held";
    return held.map((r) => `${r.task_id}, ${band(r.top_m, r.bottom_m)}, window ends in ${duration(r.ends_in_s)}`
      + (r.expires_in_s === null ? "" : `, expires in ${duration(r.expires_in_s)}`)).join("; ");
  }

  // -- the task trees -------------------------------------------------------------------------
  const collapsed = new Set();
  const nodes = new Map(); // id -> <li>
  let chosen = null; // the tree node selected (highlighted on the map)

  function nodeItem(n) {
    let item = nodes.get(n.id);
    if (!item) {
      item = document.createElement("li");
      item.className = "node";
      item.setAttribute("role", "treeitem");
      item.dataset.node = n.id;
      const row = document.createElement("div");
      row.className = "node-row";
      const toggle = document.createElement("button");
      toggle.type = "button";
      toggle.className = "toggle";
      toggle.dataset.toggle = n.id;
      const label = document.createElement("button");
      label.type = "button";
      label.className = "node-label";
      label.dataset.choose = n.id;
      for (const name of ["state", "vehicle", "progress"]) {
        const span = document.createElement("span");
        span.className = `node-${name}`;
        row.append(span);
      }
      row.prepend(toggle, label);
      const group = document.createElement("ul");
      group.setAttribute("role", "group");
      item.append(row, group);
      nodes.set(n.id, item);
    }
    return item;
  }
  function fill(item, n, names) {
    const set = (selector, text) => {
      const part = item.querySelector(`:scope > .node-row > ${selector}`);
      if (part.textContent !== text) part.textContent = text;
    };
    const leaf = !n.children.length;
    item.dataset.state = n.state;
    item.dataset.type = n.task_type;
    item.dataset.selected = chosen === n.id ? "yes" : "no";
    item.setAttribute("aria-expanded", leaf ? "false" : String(!collapsed.has(n.id)));
    set(".toggle", leaf ? "" : collapsed.has(n.id) ? "▸" : "▾");
    item.querySelector(":scope > .node-row > .toggle").disabled = leaf;
    set(".node-label", `${n.task_type} ${n.id}`);
    set(".node-state", n.state);
    item.querySelector(":scope > .node-row > .node-state").style.setProperty("--swatch", STATE_COLOURS[n.state] || "#000");
    set(".node-vehicle", n.vehicle === null || n.vehicle === undefined ? "–" : holderName(names, n.vehicle));
    set(".node-progress", finite(n.progress_pct) ? `${Math.round(n.progress_pct)} %` : "–");
    const group = item.querySelector(":scope > ul");
    group.hidden = leaf || collapsed.has(n.id);
    place(group, n.children, names);
  }
  function place(list, children, names) {
    let cursor = list.firstElementChild;
    const wanted = new Set(children.map((c) => c.id));
    for (const child of children) {
      const item = nodeItem(child);
      fill(item, child, names);
      if (item === cursor) cursor = cursor.nextElementSibling;
      else list.insertBefore(item, cursor);
    }
    for (const item of [...list.children]) if (!wanted.has(item.dataset.node)) item.remove();
  }
  let lastTree = [];
  function renderTree(s, names) {
    lastTree = s.task_tree || [];
    const root = $("task-tree");
    place(root, lastTree, names);
    for (const [id, item] of nodes) if (!item.isConnected) nodes.delete(id); // gone from the trees
    $("task-tree-empty").hidden = lastTree.length > 0;
  }
  function find(id, list) {
    for (const n of list) {
      if (n.id === id) return n;
      const inside = find(id, n.children);
      if (inside) return inside;
    }
    return null;
  }
  function choose(id) {
    chosen = chosen === id ? null : id;
    ctx.redraw();
    const n = chosen && find(chosen, lastTree);
    if (!n || !finite(n.east_m)) return;
    // bring it into view if it is not: the whole box for an area task
    const half = n.area ? Math.max(n.area.width_m, n.area.length_m) / 2 : 50;
    const bounds = L.latLngBounds([ll(n.east_m - half, n.north_m - half), ll(n.east_m + half, n.north_m + half)]);
    if (!map.getBounds().contains(bounds)) map.fitBounds(bounds.pad(0.1), { animate: false });
  }
  $("task-tree").addEventListener("click", (event) => {
    const toggle = event.target.closest("button[data-toggle]");
    if (toggle) {
      const id = toggle.dataset.toggle;
      if (collapsed.has(id)) collapsed.delete(id); else collapsed.add(id);
      ctx.redraw();
      return;
    }
    const label = event.target.closest("button[data-choose]");
    if (label) choose(label.dataset.choose);
  });

  // -- an area drawn by drag on the map (the inject form's corners) -----------------------------
  let drawing = null; // {start, rectangle} while a drag draws, or {armed: true} before it
  let swallowClick = false;
  function startDrawing(done) {
    drawing = { armed: true, done };
    map.dragging.disable();
    $("map").dataset.drawing = "yes";
  }
  function stopDrawing() {
    if (drawing && drawing.rectangle) drawing.rectangle.remove();
    drawing = null;
    map.dragging.enable();
    delete $("map").dataset.drawing;
  }
  map.on("mousedown", (event) => {
    if (!drawing || !drawing.armed) return;
    drawing = { ...drawing, armed: false, start: event.latlng,
      rectangle: L.rectangle([event.latlng, event.latlng], { className: "drawn", color: "#17324d",
        weight: 1.5, dashArray: "5 3", fillOpacity: 0.05, interactive: false }).addTo(map) };
  });
  map.on("mousemove", (event) => {
    if (drawing && drawing.start) drawing.rectangle.setBounds([drawing.start, event.latlng]);
  });
  map.on("mouseup", (event) => {
    if (!drawing || !drawing.start) return;
    const a = drawing.start, b = event.latlng, done = drawing.done;
    stopDrawing();
    swallowClick = true; // the click that ends the drag opens no new form
    setTimeout(() => { swallowClick = false; }, 0);
    done({ east_min_m: Math.min(a.lng, b.lng), north_min_m: Math.min(a.lat, b.lat),
      east_max_m: Math.max(a.lng, b.lng), north_max_m: Math.max(a.lat, b.lat) });
  });

  return {
    draw(s, names) { drawWaterspace(s, names); },
    render(s, names) { renderTree(s, names); renderWaterspace(s, names); },
    waterOf,
    chosen: () => chosen,
    choose,
    startDrawing,
    stopDrawing,
    drawing: () => drawing !== null,
    swallowsClick: () => swallowClick,
    layers: { reservations, noGo },
  };
};
