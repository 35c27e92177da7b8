// Draws the Movers grid (the lab's MAP_MOVERS: 7 x 7, walls, three boxes, the truck) and both
// movers, from above; y grows downward, as the task's (planner.movers.task). Shared by the
// participant's and the experimenter's pages; participant.js reads SCENE.
"use strict";

const MOVERS_BOX = "#b9824a", MOVERS_BOX_EDGE = "#6d4c2f";

function drawMovers(canvas, config, state) {
  const ctx = canvas.getContext("2d");
  const [nx, ny] = config.grid;
  const cell = Math.floor(Math.min(canvas.width / nx, (canvas.height - 8) / ny));
  const left = Math.round((canvas.width - nx * cell) / 2), top = 4;
  const X = (x) => left + x * cell, Y = (y) => top + y * cell;
  const cx = (x) => X(x) + cell / 2, cy = (y) => Y(y) + cell / 2;
  const font = (f, bold) => `${bold ? "bold " : ""}${Math.round(cell * f)}px sans-serif`;
  ctx.clearRect(0, 0, canvas.width, canvas.height);

  // the floor and its grid
  ctx.fillStyle = "#fafafa";
  ctx.fillRect(left, top, nx * cell, ny * cell);
  ctx.strokeStyle = "#cfd8dc"; ctx.lineWidth = 1;
  for (let x = 0; x <= nx; x++) { ctx.beginPath(); ctx.moveTo(X(x), top); ctx.lineTo(X(x), top + ny * cell); ctx.stroke(); }
  for (let y = 0; y <= ny; y++) { ctx.beginPath(); ctx.moveTo(left, Y(y)); ctx.lineTo(left + nx * cell, Y(y)); ctx.stroke(); }
  // the walls
  ctx.fillStyle = "#546e7a";
  for (const [x, y] of config.walls) ctx.fillRect(X(x), Y(y), cell, cell);

  const m = state ? state.movers : null;
  const status = m ? m.boxes : config.boxes.map(() => "at-place");
  // the truck, with the boxes loaded on it
  const [tx, ty] = config.truck;
  ctx.fillStyle = "#cde4f2";
  ctx.fillRect(X(tx) + 2, Y(ty) + 2, cell - 4, cell - 4);
  ctx.strokeStyle = "#1565c0"; ctx.lineWidth = 3;
  ctx.strokeRect(X(tx) + 3, Y(ty) + 3, cell - 6, cell - 6);
  ctx.fillStyle = "#0d47a1"; ctx.font = font(0.2, true); ctx.textAlign = "center";
  ctx.fillText("Truck", cx(tx), Y(ty) + cell * 0.26);
  const loaded = status.map((st, k) => [st, k]).filter(([st]) => st === "on-truck");
  loaded.forEach(([, k], i) => {
    const w = cell * 0.22, x0 = X(tx) + cell * 0.12 + i * (w + 2), y0 = Y(ty) + cell * 0.62;
    box(x0, y0, w, String(k + 1), 0.14);
  });
  // the boxes at their places (a box lifted leaves its place empty, outlined)
  config.boxes.forEach(([x, y], k) => {
    if (status[k] === "at-place") box(X(x) + cell * 0.15, Y(y) + cell * 0.15, cell * 0.7, `box ${k + 1}`, 0.18);
    else {
      ctx.setLineDash([5, 4]); ctx.strokeStyle = MOVERS_BOX_EDGE; ctx.lineWidth = 2;
      ctx.strokeRect(X(x) + cell * 0.15, Y(y) + cell * 0.15, cell * 0.7, cell * 0.7);
      ctx.setLineDash([]);
    }
  });
  if (!m) {   // before the round: where each of them starts
    mover(config.human_start, "her", false);
    mover(config.robot_start, "robot", false);
    return;
  }
  const together = m.human_cell[0] === m.robot_cell[0] && m.human_cell[1] === m.robot_cell[1];
  const carried = status.indexOf("carried");
  if (carried >= 0) {   // the box the two of them carry, under them, its number above them
    const [x, y] = m.human_cell;
    box(X(x) + cell * 0.06, Y(y) + cell * 0.06, cell * 0.88, "", 0.18);
    ctx.fillStyle = "#fff"; ctx.font = font(0.15, true); ctx.textAlign = "center";
    ctx.fillText(`box ${carried + 1}`, cx(x), Y(y) + cell * 0.22);
  }
  mover(m.robot_cell, "robot", together);
  mover(m.human_cell, "her", together);

  function box(x0, y0, w, label, f) {
    ctx.fillStyle = MOVERS_BOX; ctx.fillRect(x0, y0, w, w);
    ctx.strokeStyle = MOVERS_BOX_EDGE; ctx.lineWidth = 2; ctx.strokeRect(x0, y0, w, w);
    ctx.beginPath(); ctx.moveTo(x0, y0 + w / 2); ctx.lineTo(x0 + w, y0 + w / 2); ctx.stroke();
    if (label) {
      ctx.fillStyle = "#fff"; ctx.font = font(f, true); ctx.textAlign = "center";
      ctx.fillText(label, x0 + w / 2, y0 + w / 2 - 4);
    }
  }
  // her: an orange disc "You"; the robot: a blue-grey square "Robot"; side by side on one cell
  function mover([x, y], who, shared) {
    const off = shared ? (who === "her" ? -cell * 0.21 : cell * 0.21) : 0;
    const px = cx(x) + off, py = cy(y) + (shared ? cell * 0.12 : cell * 0.05);
    const r = cell * (shared ? 0.2 : 0.26);
    ctx.lineWidth = 3;
    if (who === "her") {
      ctx.fillStyle = "#e0a36f"; ctx.strokeStyle = "#5d4037";
      ctx.beginPath(); ctx.arc(px, py, r, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      ctx.fillStyle = "#3e2723";
    } else {
      ctx.fillStyle = "#455a64"; ctx.strokeStyle = "#263238";
      ctx.fillRect(px - r, py - r, 2 * r, 2 * r); ctx.strokeRect(px - r, py - r, 2 * r, 2 * r);
      ctx.fillStyle = "#fff";
    }
    ctx.font = font(who === "her" || !shared ? 0.15 : 0.12, true); ctx.textAlign = "center";
    ctx.fillText(who === "her" ? "You" : "Robot", px, py + cell * 0.05);
  }
}

// --- what her page writes beside the grid ------------------------------------------------------
const MOVERS_STATUS = {"at-place": "waiting", "carried": "being carried", "on-truck": "on the truck"};

function moversNextStep(m) {
  if (m.done) return "All three boxes are on the truck. Well done!";
  const carried = m.boxes.indexOf("carried");
  if (carried >= 0) {
    return `You and the robot carry box ${carried + 1}: move together to the truck, `
      + "then press Space (or H) there, on the same step as the robot, to load it.";
  }
  const together = m.human_cell[0] === m.robot_cell[0] && m.human_cell[1] === m.robot_cell[1];
  return together
    ? "On a box with the robot? Press Space (or H) to lift it together."
    : "Go to a box. A box is heavy: lift it with the robot, both standing on it, by pressing Space (or H).";
}

function moversMoved(a, b) {   // y grows downward: up is y - 1
  if (b[0] > a[0]) return "right";
  if (b[0] < a[0]) return "left";
  if (b[1] < a[1]) return "up";
  if (b[1] > a[1]) return "down";
  return null;
}

const MOVERS_ANSWERS = ["I'm going for box 1.", "I'm going for box 2.", "I'm going for box 3.",
                        "I'm taking it to the truck."];

const SCENE = {
  draw: drawMovers,
  keys: {h: "work", H: "work"},   // the hold key: Space, or H
  aside(s) {
    const m = s.movers;
    document.getElementById("sandwiches").innerHTML = m.boxes.map((st, k) =>
      `<span class="${st === "on-truck" ? "made" : ""}" title="box ${k + 1}: ${MOVERS_STATUS[st]}">`
      + `${st === "on-truck" ? "\u2714" : k + 1}</span>`).join("");
    document.getElementById("next").textContent = moversNextStep(m);
    document.getElementById("work").hidden = true;
  },
  moved: (prev, s) => moversMoved(prev.movers.human_cell, s.movers.human_cell),
  ask: "ask-which-box",
  askHint: " Press 1\u20133 (\u201cI'm going for box 1\u201d \u2026 \u201cbox 3\u201d) or 4 (\u201cI'm taking it to the truck\u201d).",
  answers: 4,
  said: (n) => MOVERS_ANSWERS[n - 1],
  utterance: (u) => u,   // a step record's utterance: her words
  setup() {   // the page's words are the kitchen's: Movers' own
    const set = (id, html) => { const e = document.getElementById(id); if (e) e.innerHTML = html; };
    document.title = "Moving boxes with a robot";
    set("title", "Moving boxes with a robot");
    set("intro", `<p>In this study you and a robot move <b>three heavy boxes</b> onto a
      <b>truck</b>, on the screen. A box is too heavy for one: you carry it together. The task is
      done when all three boxes are on the truck, and the faster you finish together, the
      better.</p>
      <h3>Moving a box</h3>
      <ol>
        <li>Go to a box. When you and the robot both stand on it, press <kbd>Space</kbd> on the
            same step to lift it.</li>
        <li>Carry it to the truck together: you move as one, and where you and the robot pull
            different ways, either of you may win.</li>
        <li>At the truck press <kbd>Space</kbd> together again: the box is loaded, and you both
            go back to where you started.</li>
      </ol>
      <h3>The keys</h3>
      <ul>
        <li><kbd>&larr;</kbd> <kbd>&uarr;</kbd> <kbd>&rarr;</kbd> <kbd>&darr;</kbd> (or
            <kbd>W</kbd> <kbd>A</kbd> <kbd>S</kbd> <kbd>D</kbd>) move you one square a step; the
            dark squares are walls.</li>
        <li><kbd>Space</kbd> (or <kbd>H</kbd>) is &ldquo;hold&rdquo;: lift a box, or put it down.</li>
        <li><kbd>1</kbd>&ndash;<kbd>3</kbd> tell the robot which box you are going for, and
            <kbd>4</kbd> that you are taking one to the truck. You can do this at any time, and
            the robot may ask you.</li>
      </ul>
      <h3>The robot</h3>
      <p>The robot is the other mover. It may talk to you: its words appear at the top of the
      screen and are spoken aloud (switch the voice off at the top right). There will be several
      rounds, and a few short questions between them. The experimenter starts each round.</p>`);
    set("wait-keys", "Keys: arrows or WASD move &middot; Space or H hold (lift, load) &middot; "
      + "1&ndash;3 &ldquo;I'm going for box 1&ndash;3&rdquo; &middot; 4 &ldquo;to the truck&rdquo;");
    set("progress-title", "Boxes on the truck");
    set("keys", "<kbd>&larr;</kbd><kbd>&uarr;</kbd><kbd>&rarr;</kbd><kbd>&darr;</kbd> or WASD: move<br>"
      + "<kbd>Space</kbd> or <kbd>H</kbd>: hold (lift, load)<br>"
      + "<kbd>1</kbd>&ndash;<kbd>3</kbd>: &ldquo;I'm going for box 1&hellip;3&rdquo;<br>"
      + "<kbd>4</kbd>: &ldquo;I'm taking it to the truck&rdquo;");
  },
};
