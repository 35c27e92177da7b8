// The participant's page: one websocket; the server says which phase to show.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const SECTIONS = ["connecting", "in-use", "gone", "consent", "demographics", "wait", "trial",
                  "questionnaire", "open-ended", "done", "returned"];
const KEYS = {ArrowUp: "up", ArrowDown: "down", ArrowLeft: "left", ArrowRight: "right",
              w: "up", s: "down", a: "left", d: "right", W: "up", S: "down", A: "left", D: "right",
              " ": "work", ...(SCENE.keys || {})};
// the domain's scene script (web/static/NAME.js, loaded before this one) says what her page
// draws and writes: SCENE.draw, aside, moved, ask, askHint, answers, said, setup
let ws = null, config = null, phase = null, state = null, inUse = false, finished = false;
let bannerTimer = null, saidTimer = null, held = new Set();
let pendingPress = null;          // {dir, t}: a move key press waiting to show on screen
let lost = false;                 // the connection went; the next one is a "welcome back"
let resumeAt = null;              // back in a running round: when it goes on (performance.now)
window.commplanLatency = [];      // key press -> hand drawn on screen, ms (read by tests too)
// the page hears of the pause a moment after the server set it going: a step that arrives up to
// this long before the page's own count ends is the one that follows the pause
const RESUME_SLACK_MS = 150;

function show(id) {
  for (const s of SECTIONS) $(s).hidden = s !== id;
  // she may leave the study at any time of her session (not before it is known, nor after)
  $("quit").hidden = ["connecting", "in-use", "gone", "done", "returned"].includes(id);
}
function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }

// the socket beside the page, wherever it is served (a reverse proxy's sub-path too), wss under
// TLS
function socketUrl(path) {
  const u = new URL(`${path}?token=${encodeURIComponent(token)}`, location.href);
  u.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  return u.href;
}
function connect() {
  ws = new WebSocket(socketUrl("ws"));
  ws.onmessage = (ev) => handle(JSON.parse(ev.data));
  ws.onclose = () => {
    if (inUse || finished) return;
    lost = true;
    overlay("Connection lost &mdash; reconnecting&hellip; The round is paused.", 0, "lost");
    // a server that is up but refuses this address (403) will not take it back: say so, once
    fetch(location.href, {cache: "no-store"}).then((r) => {
      if (r.status === 403) { show("gone"); finished = true; }
      else if (r.status === 410) location.reload();   // she left the study: the server says so
      else setTimeout(connect, 1000);
    }, () => setTimeout(connect, 1000));
  };
}

function handle(msg) {
  if (msg.type === "in_use") { inUse = true; show("in-use"); return; }
  if (msg.type === "config") { config = msg; setupOnce(); return; }
  if (msg.type === "phase") { setPhase(msg); return; }
  if (msg.type === "state") { onState(msg); return; }
  if (msg.type === "resuming") { resuming(msg); return; }
  if (msg.type === "paused") { overlay("Paused by the experimenter. Please wait.", 0, "paused"); return; }
  if (msg.type === "resumed") { overlay(null); return; }
  if (msg.type === "aborted") { overlay("The experimenter stopped this round.", 0, "aborted"); return; }
  if (msg.type === "form_ok") { $("form-error").hidden = true; return; }
  if (msg.type === "form_error") formError(msg.error);
}

// back in a running round (a reload, a lost connection): it stands still for a moment, from
// the step after the one in progress; the message stays until a step comes after that moment
function resuming(msg) {
  resumeAt = performance.now() + 1000 * msg.in_s;
  lost = false;
  let left = Math.ceil(msg.in_s);
  const text = () => `Welcome back &mdash; the round goes on in ${left} s&hellip;`;
  overlay(text(), 0, "welcome");
  const tick = setInterval(() => {
    left -= 1;
    if (overlayKind !== "welcome" || left <= 0) { clearInterval(tick); return; }
    overlay(text(), 0, "welcome");
  }, 1000);
}

let setUp = false;
function setupOnce() {
  if (setUp) return;
  setUp = true;
  const voice = localStorage.getItem("commplan-voice");
  $("voice").checked = voice === null ? config.live.speech : voice === "on";
  $("voice").onchange = () => localStorage.setItem("commplan-voice", $("voice").checked ? "on" : "off");
  $("consent-text").textContent = config.questionnaire.consent;
  $("quit").onclick = () => {
    $("quit").blur();   // a Space held for work must never press it
    if (confirm("Leave the study now? You cannot come back to it. What you did so far is kept.")) {
      send({type: "quit"});
    }
  };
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
      if (q.describe && q.describe.length) {   // "Prefer to self-describe": her own words
        const t = document.createElement("input");
        t.type = "text"; t.name = `${q.id}_text`; t.maxLength = config.questionnaire.max_describe; t.hidden = true;
        t.className = "describe"; t.placeholder = "In your own words (optional)";
        t.setAttribute("aria-label", `${q.text}: in your own words`);
        box.appendChild(t);
        box.addEventListener("change", () => {
          const c = box.querySelector(`input[name="${q.id}"]:checked`);
          t.hidden = !(c && q.describe.includes(c.value));
          if (!t.hidden) t.focus();
        });
      }
    } else if (q.kind === "number") {
      const i = document.createElement("input");
      i.type = "number"; i.name = q.id;
      if (q.low !== null) i.min = q.low;
      if (q.high !== null) i.max = q.high;
      box.appendChild(i);
    } else {
      const t = document.createElement("textarea");
      t.name = q.id; t.rows = 3; t.maxLength = config.questionnaire.max_text;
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
        const t = f.elements[`${q.id}_text`];
        if (c && t && q.describe.includes(c.value) && t.value.trim() !== "") answers[`${q.id}_text`] = t.value.trim();
      } else {
        const v = f.elements[q.id].value.trim();
        if (v !== "") answers[q.id] = q.kind === "number" ? Number(v) : v;
      }
    }
    const missing = fields.filter((q) => q.required && !(q.id in answers));
    const boxes = [...f.querySelectorAll("fieldset")];
    markMissing(fields.map((q, i) => [boxes[i], missing.includes(q)]));
    if (missing.length) { formError("Please answer: " + missing.map((q) => q.text).join("; "), f); return; }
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
    const rows = [...table.querySelectorAll("tr")].slice(1);
    q.items.forEach((item, i) => {
      const c = f.querySelector(`input[name="${item.id}"]:checked`);
      if (c) answers[item.id] = Number(c.value); else missing.push(item);
      rows[i].dataset.item = item.id;
    });
    markMissing(q.items.map((item, i) => [rows[i], missing.includes(item)]));
    if (missing.length) {
      const which = missing.length === 1 ? "1 statement is" : `${missing.length} statements are`;
      formError(`Please answer every statement (${missing.length} left): ${which} marked in red.`, f);
      return;
    }
    send({type: "form", form: "questionnaire", answers});
  };
  // a row answered at last is no longer marked
  f.addEventListener("change", (e) => { const tr = e.target.closest("tr"); if (tr) tr.classList.remove("missing"); });
}

// mark (or unmark) each [element, missing] pair; the first missing one is scrolled into view
function markMissing(pairs) {
  let first = null;
  for (const [el, miss] of pairs) {
    if (!el) continue;
    el.classList.toggle("missing", miss);
    if (miss && !first) first = el;
  }
  if (first) {
    first.scrollIntoView({block: "center"});
    const input = first.querySelector("input");
    if (input) input.focus({preventScroll: true});
  }
}

// the error goes just above the form's button, where she is looking, and stays in view
function formError(text, form) {
  const e = $("form-error");
  e.textContent = text;
  e.hidden = false;
  const f = form || document.querySelector("section:not([hidden]) form");
  if (f) {
    const button = f.querySelector("button[type=submit]");
    f.insertBefore(e, button);
    if (!f.querySelector(".missing")) e.scrollIntoView({block: "nearest"});
  }
}

function resetForm(id) {
  const f = $(id);
  if (f) { f.reset(); for (const el of f.querySelectorAll(".missing")) el.classList.remove("missing"); }
  for (const t of document.querySelectorAll("input.describe")) t.hidden = true;
  $("form-error").hidden = true;
}

function setPhase(msg) {
  const previous = phase;
  phase = msg;
  const back = lost && msg.phase !== "starting";   // the first phase after a lost connection
  if (back) lost = false;
  $("welcome").hidden = true;
  $("round").textContent = msg.rounds ? `Round ${msg.round} of ${msg.rounds}` : "";
  if (msg.phase === "starting") { show("connecting"); return; }
  if (msg.phase === "returned") {   // she quit: the panel's return link, if the study has one
    finished = true;
    show("returned");
    if (msg.return_url) {
      $("return-link").href = msg.return_url;
      $("return").hidden = false;
      setTimeout(() => { location.href = msg.return_url; }, 5000);
    }
    return;
  }
  if (msg.phase === "done") {
    finished = true;
    show("done");
    if (msg.completion_url) {   // a recruiting panel's completion link: she is sent back there
      const a = $("completion-link");
      a.href = msg.completion_url;
      $("completion").hidden = false;
      setTimeout(() => { location.href = msg.completion_url; }, 5000);
    }
    return;
  }
  if (["consent", "demographics", "questionnaire", "open-ended"].includes(msg.phase)) {
    if (!previous || previous.phase !== msg.phase) resetForm(`${msg.phase}-form`);
    if (back) welcome("Welcome back \u2014 you are connected again. Please carry on where you were.");
    show(msg.phase);
    window.scrollTo(0, 0);
    return;
  }
  if (msg.phase === "wait") {
    const justPlayed = previous && previous.phase === "trial" && !back;
    $("wait-title").textContent = msg.interrupted ? "Welcome back"
      : msg.aborted ? "Round stopped"
      : justPlayed ? "Round finished \u2014 well done!"
      : msg.training ? "Practice round" : `Round ${msg.round} of ${msg.rounds}`;
    $("wait-text").textContent = (msg.interrupted
      ? `Round ${msg.round} was interrupted. It starts again from its beginning when the experimenter is ready. `
      : msg.aborted
      ? `The experimenter stopped round ${msg.round}. It starts again from its beginning when the experimenter is ready. `
      : (back ? "Welcome back \u2014 you are connected again. " : "")
        + (msg.training ? "The next round is a practice round, to learn the keys. " : "")
        + "The next round starts when the experimenter is ready.");
    show("wait");
    return;
  }
  if (msg.phase === "countdown") {
    show("trial");
    state = null;  // the last round's kitchen is not this one's
    $("banner").hidden = true;
    SCENE.draw($("kitchen"), config, null);
    overlay(`${msg.training ? "Practice round" : "Round " + msg.round} starts in ${msg.seconds}&hellip;`, 0, "countdown");
    return;
  }
  if (msg.phase === "trial") {
    show("trial");
    if (!previous || previous.phase !== "trial") { if (overlayKind !== "welcome") overlay(null); }
  }
}

function welcome(text) { const w = $("welcome"); w.textContent = text; w.hidden = false; }

let overlayTimer = null, overlayKind = null;
function overlay(html, ms, kind) {
  clearTimeout(overlayTimer);
  overlayKind = html ? (kind || "note") : null;
  $("overlay").hidden = !html;
  if (html) $("overlay").innerHTML = html;
  if (html && ms) overlayTimer = setTimeout(() => { overlay(null); }, ms);
}

function onState(s) {
  const prev = state;
  state = s;
  if (!config) return;
  if (resumeAt !== null) {   // back in the round: the first step after the pause clears it
    if (performance.now() >= resumeAt - RESUME_SLACK_MS) { resumeAt = null; overlay(null); }
  } else if (phase && phase.phase === "trial" && ["countdown", "lost"].includes(overlayKind)) overlay(null);
  SCENE.draw($("kitchen"), config, s);
  SCENE.aside(s);
  safetyNote(s);
  if (s.message_text) robotSays(s.message, s.message_text, s.message_note);
  // key press -> screen: the hand moved in the pressed direction, now on screen
  if (pendingPress && prev && SCENE.moved(prev, s) === pendingPress.dir) {
    const t = pendingPress.t;
    pendingPress = null;
    requestAnimationFrame(() => {   // sent at once: the trial's summary counts every one
      const ms = performance.now() - t;
      window.commplanLatency.push(ms);
      send({type: "latency", ms: [ms]});
    });
  } else if (pendingPress && performance.now() - pendingPress.t > 1500) {
    pendingPress = null;  // the move was refused (a wall, the arm, working): nothing to time
  }
}

// the arm held for her: first the plain fact; once it has held `[live] hold_warn_steps` steps
// (and she is not working at a station) what to do, since a polite person would wait for ever
function safetyNote(s) {
  const p = $("safety"), hold = s.hold || {};
  p.hidden = !(s.safety_stop || hold.warn);
  p.classList.toggle("urgent", !!hold.warn);
  if (hold.retreating) p.textContent = "The robot arm is moving back out of your way. You can go on.";
  else if (hold.warn) {
    p.textContent = "Please move your hand away from the robot arm: it waits for you, "
      + "and cannot move while your hand is next to it."
      + (hold.retreat_after ? " If you stay, it will move back out of your way in a moment." : "");
  } else p.textContent = "The robot arm has stopped because your hand is close to it.";
}

function robotSays(id, text, note) {
  const asking = id === SCENE.ask;
  const b = $("banner");
  b.innerHTML = "";
  const who = document.createElement("b");
  who.textContent = asking ? "Robot asks: " : "Robot: ";
  b.appendChild(who);
  b.appendChild(document.createTextNode(text));
  const hintText = asking ? SCENE.askHint : note;
  if (hintText) {
    const hint = document.createElement("span");
    hint.className = "hint";
    hint.textContent = hintText;
    b.appendChild(hint);
  }
  b.className = "banner" + (asking ? " ask" : "");
  b.hidden = false;
  b.dataset.message = id;
  clearTimeout(bannerTimer);
  bannerTimer = setTimeout(() => { b.hidden = true; }, asking ? 10000 : 6000);
  if ($("voice").checked && window.speechSynthesis) {
    speechSynthesis.cancel();
    // the robot's own words (Appendix D), without the board's labels in brackets
    speechSynthesis.speak(new SpeechSynthesisUtterance(text.replace(/ \((L\d)\)|, (L\d)\)/g, (m, a, b) => (b ? ")" : ""))));
  }
}

function inTrial() { return phase && phase.phase === "trial"; }

document.addEventListener("keydown", (e) => {
  if (!inTrial()) return;
  if (e.key >= "1" && e.key <= String(SCENE.answers)) {
    send({type: "say", landmark: Number(e.key)});
    $("said").textContent = `You said: \u201c${SCENE.said(Number(e.key))}\u201d`;
    $("said").hidden = false;
    clearTimeout(saidTimer);
    saidTimer = setTimeout(() => { $("said").hidden = true; }, 4000);
    if ($("banner").dataset.message === SCENE.ask) $("banner").hidden = true;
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

if (SCENE.setup) SCENE.setup();   // the domain's own words on the page
show("connecting");
connect();
