// The participant's page: one websocket; the server says which phase to show.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const SECTIONS = ["connecting", "in-use", "consent", "demographics", "wait", "trial",
                  "questionnaire", "open-ended", "done"];
const KEYS = {ArrowUp: "up", ArrowDown: "down", ArrowLeft: "left", ArrowRight: "right",
              w: "up", s: "down", a: "left", d: "right", W: "up", S: "down", A: "left", D: "right",
              " ": "work"};
const ACTIVITY = {collect: "Collecting ingredients", cook: "Cooking", wrap: "Wrapping"};
let ws = null, config = null, phase = null, state = null, inUse = false, finished = false;
let bannerTimer = null, saidTimer = null, lastPhase = null, held = new Set();
let pendingPress = null;          // {dir, t}: a move key press waiting to show on screen
const latencyBuffer = [];
window.commplanLatency = [];      // key press -> hand drawn on screen, ms (read by tests too)

function show(id) { for (const s of SECTIONS) $(s).hidden = s !== id; }
function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }

function connect() {
  ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws?token=${encodeURIComponent(token)}`);
  ws.onmessage = (ev) => handle(JSON.parse(ev.data));
  ws.onclose = () => {
    if (inUse || finished) return;
    overlay("Connection lost &mdash; reconnecting&hellip; The round is paused.");
    setTimeout(connect, 1000);
  };
}

function handle(msg) {
  if (msg.type === "in_use") { inUse = true; show("in-use"); return; }
  if (msg.type === "config") { config = msg; setupOnce(); return; }
  if (msg.type === "phase") { setPhase(msg); return; }
  if (msg.type === "state") { onState(msg); return; }
  if (msg.type === "paused") { overlay("Paused by the experimenter. Please wait."); return; }
  if (msg.type === "resumed") { overlay(null); return; }
  if (msg.type === "aborted") { overlay("The experimenter stopped this round."); return; }
  if (msg.type === "form_ok") { $("form-error").hidden = true; return; }
  if (msg.type === "form_error") { $("form-error").textContent = msg.error; $("form-error").hidden = false; }
}

let setUp = false;
function setupOnce() {
  if (setUp) return;
  setUp = true;
  const voice = localStorage.getItem("commplan-voice");
  $("voice").checked = voice === null ? config.live.speech : voice === "on";
  $("voice").onchange = () => localStorage.setItem("commplan-voice", $("voice").checked ? "on" : "off");
  $("consent-text").textContent = config.questionnaire.consent;
  $("agree").onchange = () => { $("consent-submit").disabled = !$("agree").checked; };
  $("consent-form").onsubmit = (e) => { e.preventDefault(); send({type: "form", form: "consent", answers: {agree: true}}); };
  buildFields("demographics-form", config.questionnaire.demographics, "demographics", "Continue");
  buildFields("open-ended-form", config.questionnaire.open_ended, "open-ended", "Finish");
  buildLikert();
}

function buildFields(formId, fields, form, label) {
  const f = $(formId);
  for (const q of fields) {
    const box = document.createElement("fieldset");
    const legend = document.createElement("legend");
    legend.textContent = q.text + (q.required ? " *" : "");
    box.appendChild(legend);
    if (q.kind === "choice") {
      for (const c of q.choices) {
        const l = document.createElement("label");
        l.className = "choice";
        l.innerHTML = `<input type="radio" name="${q.id}"> `;
        l.firstChild.value = c;
        l.appendChild(document.createTextNode(c));
        box.appendChild(l);
      }
    } else if (q.kind === "number") {
      const i = document.createElement("input");
      i.type = "number"; i.name = q.id;
      if (q.low !== null) i.min = q.low;
      if (q.high !== null) i.max = q.high;
      box.appendChild(i);
    } else {
      const t = document.createElement("textarea");
      t.name = q.id; t.rows = 3; t.maxLength = 4000;
      box.appendChild(t);
    }
    f.appendChild(box);
  }
  const b = document.createElement("button");
  b.type = "submit"; b.textContent = label;
  f.appendChild(b);
  f.onsubmit = (e) => {
    e.preventDefault();
    const answers = {};
    for (const q of fields) {
      if (q.kind === "choice") {
        const c = f.querySelector(`input[name="${q.id}"]:checked`);
        if (c) answers[q.id] = c.value;
      } else {
        const v = f.elements[q.id].value.trim();
        if (v !== "") answers[q.id] = q.kind === "number" ? Number(v) : v;
      }
    }
    const missing = fields.filter((q) => q.required && !(q.id in answers));
    if (missing.length) { formError("Please answer: " + missing.map((q) => q.text).join("; ")); return; }
    send({type: "form", form, answers});
  };
}

function buildLikert() {
  const q = config.questionnaire, f = $("questionnaire-form");
  const table = document.createElement("table");
  table.className = "likert";
  let head = `<tr><th></th>`;
  for (let v = 1; v <= q.points; v++) {
    const word = v === 1 ? q.low_label : v === q.points ? q.high_label : "";
    head += `<th>${v}<br><small>${word}</small></th>`;
  }
  table.innerHTML = head + "</tr>";
  for (const item of q.items) {
    const tr = document.createElement("tr");
    const td = document.createElement("td");
    td.textContent = item.text;
    tr.appendChild(td);
    for (let v = 1; v <= q.points; v++) {
      const c = document.createElement("td");
      c.innerHTML = `<label><input type="radio" name="${item.id}" value="${v}" aria-label="${v}"></label>`;
      tr.appendChild(c);
    }
    table.appendChild(tr);
  }
  f.appendChild(table);
  const b = document.createElement("button");
  b.type = "submit"; b.textContent = "Continue";
  f.appendChild(b);
  f.onsubmit = (e) => {
    e.preventDefault();
    const answers = {}, missing = [];
    for (const item of q.items) {
      const c = f.querySelector(`input[name="${item.id}"]:checked`);
      if (c) answers[item.id] = Number(c.value); else missing.push(item);
    }
    if (missing.length) { formError(`Please answer every statement (${missing.length} left).`); return; }
    send({type: "form", form: "questionnaire", answers});
  };
}

function formError(text) { $("form-error").textContent = text; $("form-error").hidden = false; }

function resetForm(id) { const f = $(id); if (f) f.reset(); $("form-error").hidden = true; }

function setPhase(msg) {
  const previous = phase;
  phase = msg;
  $("round").textContent = msg.rounds ? `Round ${msg.round} of ${msg.rounds}` : "";
  if (msg.phase === "starting") { show("connecting"); return; }
  if (msg.phase === "done") { finished = true; show("done"); return; }
  if (["consent", "demographics", "questionnaire", "open-ended"].includes(msg.phase)) {
    if (!previous || previous.phase !== msg.phase) resetForm(`${msg.phase}-form`);
    show(msg.phase);
    window.scrollTo(0, 0);
    return;
  }
  if (msg.phase === "wait") {
    const justPlayed = previous && previous.phase === "trial";
    $("wait-title").textContent = justPlayed ? "Round finished \u2014 well done!"
      : msg.training ? "Practice round" : `Round ${msg.round} of ${msg.rounds}`;
    $("wait-text").textContent = (msg.training ? "The next round is a practice round, to learn the keys. " : "")
      + "The next round starts when the experimenter is ready.";
    show("wait");
    return;
  }
  if (msg.phase === "countdown") {
    show("trial");
    state = null;  // the last round's kitchen is not this one's
    $("banner").hidden = true;
    drawKitchen($("kitchen"), config, null);
    overlay(`${msg.training ? "Practice round" : "Round " + msg.round} starts in ${msg.seconds}&hellip;`);
    return;
  }
  if (msg.phase === "trial") {
    show("trial");
    if (!previous || previous.phase !== "trial") overlay(null);
    else overlay("Welcome back &mdash; continuing in a moment&hellip;", 2000);
  }
}

let overlayTimer = null;
function overlay(html, ms) {
  clearTimeout(overlayTimer);
  $("overlay").hidden = !html;
  if (html) $("overlay").innerHTML = html;
  if (html && ms) overlayTimer = setTimeout(() => { $("overlay").hidden = true; }, ms);
}

function nextStep(k, s) {
  if (s.work) return `${ACTIVITY[s.work.activity]} at ${s.work.landmark} \u2014 keep holding Space.`;
  if (s.due) return `Hold Space here to ${s.due.activity === "collect" ? "collect the ingredients" : s.due.activity}.`;
  switch (k.human_stage) {
    case "need-ingredients": return "Go to the pantry (L5) for ingredients.";
    case "have-ingredients": return "Go to L1 or L2 to cook.";
    case "cooked-at-L1": return "Go to L3 to wrap the sandwich.";
    case "cooked-at-L2": return "Go to L4 to wrap the sandwich.";
    default: return "All four sandwiches are done! Move your hand to the pantry (L5), out of the robot's way, while it finishes the juice.";
  }
}

function onState(s) {
  const prev = state;
  state = s;
  if (!config) return;
  if (phase && phase.phase === "trial" && !$("overlay").innerHTML.includes("Welcome")) overlay(null);
  const k = s.kitchen;
  drawKitchen($("kitchen"), config, s);
  const wrapping = s.work && s.work.activity === "wrap";
  const done = k.sandwiches_done - (wrapping ? 1 : 0);
  $("sandwiches").innerHTML = [0, 1, 2, 3].map((i) => `<span class="${i < done ? "made" : ""}">${i < done ? "\u2714" : i + 1}</span>`).join("");
  $("next").textContent = nextStep(k, s);
  $("work").hidden = !s.work;
  if (s.work) $("work-bar").style.width = `${Math.round(100 * s.work.held / s.work.needed)}%`;
  $("safety").hidden = !s.safety_stop;
  if (s.message_text) robotSays(s.message, s.message_text);
  // key press -> screen: the hand moved in the pressed direction, now on screen
  if (pendingPress && prev && moved(prev.kitchen.human_cell, k.human_cell) === pendingPress.dir) {
    const t = pendingPress.t;
    pendingPress = null;
    requestAnimationFrame(() => {
      const ms = performance.now() - t;
      window.commplanLatency.push(ms);
      latencyBuffer.push(ms);
      if (latencyBuffer.length >= 10) send({type: "latency", ms: latencyBuffer.splice(0)});
    });
  } else if (pendingPress && performance.now() - pendingPress.t > 1500) {
    pendingPress = null;  // the move was refused (a wall, the arm, working): nothing to time
  }
}

function moved(a, b) {
  if (b[0] > a[0]) return "right";
  if (b[0] < a[0]) return "left";
  if (b[1] > a[1]) return "up";
  if (b[1] < a[1]) return "down";
  return null;
}

function robotSays(id, text) {
  const asking = id === "ask-where";
  const b = $("banner");
  b.innerHTML = "";
  const who = document.createElement("b");
  who.textContent = asking ? "Robot asks: " : "Robot: ";
  b.appendChild(who);
  b.appendChild(document.createTextNode(text));
  if (asking) {
    const hint = document.createElement("span");
    hint.className = "hint";
    hint.textContent = " Press 1\u20135 to answer (\u201cI am going to L1\u201d \u2026 \u201cL5\u201d).";
    b.appendChild(hint);
  }
  b.className = "banner" + (asking ? " ask" : "");
  b.hidden = false;
  b.dataset.message = id;
  clearTimeout(bannerTimer);
  bannerTimer = setTimeout(() => { b.hidden = true; }, asking ? 10000 : 6000);
  if ($("voice").checked && window.speechSynthesis) {
    speechSynthesis.cancel();
    speechSynthesis.speak(new SpeechSynthesisUtterance(text));
  }
}

function inTrial() { return phase && phase.phase === "trial"; }

document.addEventListener("keydown", (e) => {
  if (!inTrial()) return;
  if (e.key >= "1" && e.key <= "5") {
    send({type: "say", landmark: Number(e.key)});
    $("said").textContent = `You said: \u201cI am going to L${e.key}.\u201d`;
    $("said").hidden = false;
    clearTimeout(saidTimer);
    saidTimer = setTimeout(() => { $("said").hidden = true; }, 4000);
    if ($("banner").dataset.message === "ask-where") $("banner").hidden = true;
    e.preventDefault();
    return;
  }
  const key = KEYS[e.key];
  if (!key) return;
  e.preventDefault();
  if (e.repeat || held.has(key)) return;
  held.add(key);
  if (key !== "work") pendingPress = {dir: key, t: performance.now()};
  send({type: "key", key, down: true});
});
document.addEventListener("keyup", (e) => {
  const key = KEYS[e.key];
  if (!key || !held.has(key)) return;
  held.delete(key);
  send({type: "key", key, down: false});
});
window.addEventListener("blur", () => {  // a key released outside the page would stay held
  for (const key of held) send({type: "key", key, down: false});
  held.clear();
});

show("connecting");
connect();
