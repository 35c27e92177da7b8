// Draws the kitchen from the human's side: her hand at the bottom, the robot's base beyond the
// table at the top. Shared by the participant's and the experimenter's pages.
"use strict";

const KITCHEN_NAMES = {L1: "Cook", L2: "Cook", L3: "Wrap", L4: "Wrap", L5: "Pantry", L6: "Juice refill"};
const KITCHEN_COLORS = {L1: "#f6d7a7", L2: "#f6d7a7", L3: "#cfe3c6", L4: "#cfe3c6",
                        L5: "#d8d3ee", L6: "#cde4f2"};

function drawKitchen(canvas, config, state) {
  const ctx = canvas.getContext("2d");
  const [nx, ny] = config.grid;
  const cell = Math.floor(Math.min(canvas.width / nx, canvas.height / (ny + 1.1)));
  const top = Math.round(cell * 1.1);                 // the robot's side, beyond the table
  const left = Math.round((canvas.width - nx * cell) / 2);
  const X = (x) => left + x * cell;                     // cell's left edge
  const Y = (y) => top + (ny - 1 - y) * cell;           // cell's top edge (y = 0 nearest her)
  const cx = (x) => X(x) + cell / 2, cy = (y) => Y(y) + cell / 2;
  ctx.clearRect(0, 0, canvas.width, canvas.height);

  // beyond the table: the robot's base
  ctx.fillStyle = "#eceff1";
  ctx.fillRect(left, 0, nx * cell, top - 6);
  ctx.fillStyle = "#607d8b";
  ctx.font = `${Math.round(cell * 0.14)}px sans-serif`;
  ctx.textAlign = "left";
  ctx.fillText("robot side", left + 8, Math.round(cell * 0.2));
  // the table
  ctx.fillStyle = "#fafafa";
  ctx.fillRect(left, top, nx * cell, ny * cell);
  ctx.strokeStyle = "#cfd8dc";
  ctx.lineWidth = 1;
  for (let x = 0; x <= nx; x++) { ctx.beginPath(); ctx.moveTo(X(x), top); ctx.lineTo(X(x), top + ny * cell); ctx.stroke(); }
  for (let y = 0; y <= ny; y++) { ctx.beginPath(); ctx.moveTo(left, top + y * cell); ctx.lineTo(left + nx * cell, top + y * cell); ctx.stroke(); }
  ctx.fillStyle = "#607d8b";
  ctx.textAlign = "center";
  ctx.fillText("your side", left + nx * cell / 2, top + ny * cell + Math.round(cell * 0.16));

  const k = state ? state.kitchen : null;
  // landmarks
  for (const [name, [x, y]] of Object.entries(config.landmarks)) {
    ctx.fillStyle = KITCHEN_COLORS[name];
    ctx.fillRect(X(x) + 3, Y(y) + 3, cell - 6, cell - 6);
    ctx.fillStyle = "#263238";
    ctx.textAlign = "left";
    ctx.font = `bold ${Math.round(cell * 0.2)}px sans-serif`;
    ctx.fillText(name, X(x) + 8, Y(y) + Math.round(cell * 0.24));
    ctx.font = `${Math.round(cell * 0.14)}px sans-serif`;
    ctx.fillText(KITCHEN_NAMES[name], X(x) + 8, Y(y) + Math.round(cell * 0.42));
  }
  // the cups at L1-L4, and the pitcher at L6
  ["L1", "L2", "L3", "L4"].forEach((name, i) => {
    const [x, y] = config.landmarks[name];
    const filled = k ? k.cups_filled[i] : false;
    const w = cell * 0.2, h = cell * 0.26, x0 = X(x) + cell - w - 10, y0 = Y(y) + cell - h - 10;
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(x0, y0, w, h);
    if (filled) { ctx.fillStyle = "#ff9800"; ctx.fillRect(x0, y0 + h * 0.25, w, h * 0.75); }
    ctx.strokeStyle = "#455a64"; ctx.lineWidth = 2; ctx.strokeRect(x0, y0, w, h);
  });
  {
    const [x, y] = config.landmarks.L6;
    const level = k ? k.pitcher : config.pitcher_capacity;
    const w = cell * 0.24, h = cell * 0.34, x0 = X(x) + cell - w - 10, y0 = Y(y) + cell - h - 10;
    ctx.fillStyle = "#ffffff"; ctx.fillRect(x0, y0, w, h);
    ctx.fillStyle = "#ff9800";
    const f = level / config.pitcher_capacity;
    ctx.fillRect(x0, y0 + h * (1 - f), w, h * f);
    ctx.strokeStyle = "#455a64"; ctx.lineWidth = 2; ctx.strokeRect(x0, y0, w, h);
    ctx.fillStyle = "#263238"; ctx.font = `${Math.round(cell * 0.12)}px sans-serif`;
    ctx.textAlign = "right";
    ctx.fillText("pitcher", x0 - 4, y0 + h - 2);
  }
  if (!k) return;

  // the robot's target, then the arm from its base to the end effector
  const r = k.robot;
  if (r.target) {
    const [tx, ty] = config.landmarks[r.target];
    ctx.setLineDash([8, 6]); ctx.strokeStyle = "#1565c0"; ctx.lineWidth = 3;
    ctx.strokeRect(X(tx) + 6, Y(ty) + 6, cell - 12, cell - 12);
    ctx.setLineDash([]);
  }
  const [hx, hy] = config.robot_home;
  const [ex, ey] = r.end_effector;
  const bx = cx(hx), by = Math.round(top * 0.35);
  const px = cx(ex), py = cy(ey);
  const home = r.config === "home";  // parked beyond the table: folded, no elbow
  const mx = home ? bx : (bx + px) / 2 + (px >= bx ? cell * 0.35 : -cell * 0.35);
  const my = home ? (by + py) / 2 : (by + py) / 2 - cell * 0.2;
  ctx.strokeStyle = state.safety_stop ? "#c62828" : "#546e7a";
  ctx.lineCap = "round"; ctx.lineWidth = Math.round(cell * 0.16);
  ctx.beginPath(); ctx.moveTo(bx, by); ctx.lineTo(mx, my); ctx.lineTo(px, py); ctx.stroke();
  ctx.fillStyle = "#37474f";
  ctx.beginPath(); ctx.arc(bx, by, cell * 0.18, 0, 2 * Math.PI); ctx.fill();
  ctx.fillStyle = state.safety_stop ? "#c62828" : "#263238";
  ctx.beginPath(); ctx.arc(px, py, cell * 0.13, 0, 2 * Math.PI); ctx.fill();
  ctx.fillStyle = "#ffffff"; ctx.font = `bold ${Math.round(cell * 0.12)}px sans-serif`;
  ctx.textAlign = "center"; ctx.fillText("arm", px, py + 4);

  // her hand
  const [ux, uy] = k.human_cell;
  ctx.fillStyle = state.collision ? "#c62828" : "#e0a36f";
  const hy0 = cy(uy) + cell * 0.14;  // below the station's name
  ctx.beginPath(); ctx.arc(cx(ux), hy0, cell * 0.2, 0, 2 * Math.PI); ctx.fill();
  ctx.strokeStyle = "#5d4037"; ctx.lineWidth = 3; ctx.stroke();
  ctx.fillStyle = "#3e2723"; ctx.font = `bold ${Math.round(cell * 0.15)}px sans-serif`;
  ctx.fillText("You", cx(ux), hy0 + cell * 0.05);
  if (state.work) {  // progress of the activity she is holding Space for
    const f = Math.min(1, state.work.held / state.work.needed);
    ctx.strokeStyle = "#2e7d32"; ctx.lineWidth = 6;
    ctx.beginPath();
    ctx.arc(cx(ux), hy0, cell * 0.27, -Math.PI / 2, -Math.PI / 2 + 2 * Math.PI * f);
    ctx.stroke();
  }
}

// --- what her page writes beside the board (participant.js reads SCENE) ----------------------
const KITCHEN_ACTIVITY = {collect: "Collecting ingredients", cook: "Cooking", wrap: "Wrapping"};

function kitchenNextStep(k, s) {
  if (s.work) return `${KITCHEN_ACTIVITY[s.work.activity]} at ${s.work.landmark} \u2014 keep holding Space.`;
  if (s.due) return `Hold Space here to ${s.due.activity === "collect" ? "collect the ingredients" : s.due.activity}.`;
  switch (k.human_stage) {
    case "need-ingredients": return "Go to the pantry (L5) for ingredients.";
    case "have-ingredients": return "Go to L1 or L2 to cook.";
    case "cooked-at-L1": return "Go to L3 to wrap the sandwich.";
    case "cooked-at-L2": return "Go to L4 to wrap the sandwich.";
    default: return "All four sandwiches are done! Move your hand to the pantry (L5), out of the robot's way, while it finishes the juice.";
  }
}

// the direction her hand went from cell a to cell b (y = 0 is nearest her: up is y + 1)
function kitchenMoved(a, b) {
  if (b[0] > a[0]) return "right";
  if (b[0] < a[0]) return "left";
  if (b[1] > a[1]) return "up";
  if (b[1] < a[1]) return "down";
  return null;
}

const SCENE = {
  draw: drawKitchen,
  aside(s) {
    const k = s.kitchen;
    const wrapping = s.work && s.work.activity === "wrap";
    const done = k.sandwiches_done - (wrapping ? 1 : 0);
    document.getElementById("sandwiches").innerHTML = [0, 1, 2, 3].map((i) => `<span class="${i < done ? "made" : ""}">${i < done ? "\u2714" : i + 1}</span>`).join("");
    document.getElementById("next").textContent = kitchenNextStep(k, s);
    document.getElementById("work").hidden = !s.work;
    if (s.work) document.getElementById("work-bar").style.width = `${Math.round(100 * s.work.held / s.work.needed)}%`;
  },
  moved: (prev, s) => kitchenMoved(prev.kitchen.human_cell, s.kitchen.human_cell),
  ask: "ask-where",
  askHint: " Press 1\u20135 to answer (\u201cI am going to L1\u201d \u2026 \u201cL5\u201d).",
  answers: 5,
  said: (n) => `I am going to L${n}.`,
  utterance: (u) => `I am going to ${u}`,   // a step record's utterance: "L3"
};
