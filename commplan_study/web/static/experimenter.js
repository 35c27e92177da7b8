"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
let ws = null, config = null, phase = null, status = null;

function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }
// the socket beside the page, wherever it is served (a reverse proxy's sub-path too), wss under
// TLS
function socketUrl(path) {
  const u = new URL(`${path}?token=${encodeURIComponent(token)}`, location.href);
  u.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  return u.href;
}
function connect() {
  ws = new WebSocket(socketUrl("ws/experimenter"));
  ws.onopen = () => { $("conn").textContent = "connected to the session"; };
  ws.onclose = () => {
    if (status && (status.done || status.returned)) {   // over: the server has stopped for good
      $("conn").textContent = "session ended (server stopped)";
      for (const c of ["start", "pause", "resume", "abort"]) $(c).disabled = true;
      return;
    }
    $("conn").textContent = "session server not reachable (stopped?) \u2014 retrying; the same command restarts it";
    serverGone();
    setTimeout(connect, 2000);
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "config") { config = m; $("pid").textContent = m.participant; }
    else if (m.type === "phase") {
      phase = m;
      if (config && !["trial", "countdown"].includes(m.phase)) {   // no trial: no stale board
        SCENE.draw($("kitchen"), config, null);
        $("robot-said").textContent = "";
      }
      render();
    }
    else if (m.type === "status") { status = m; render(); }
    else if (m.type === "noted") noted(m);
    else if (m.type === "state" && config) {
      SCENE.draw($("kitchen"), config, m);
      if (m.message_text) $("robot-said").textContent = `step ${m.step}: robot said \u201c${m.message_text}\u201d`;
      if (m.utterance) $("robot-said").textContent = `step ${m.step}: participant said \u201c${SCENE.utterance(m.utterance)}\u201d`;
      if (status) {
        status.step = m.step; status.missed = m.missed;
        if (m.hold) status.hold = {...status.hold, steps: m.hold.steps, warned: m.hold.warn, retreating: m.hold.retreating};
        render();
      }
    }
  };
}

// the server is gone: what the Now card said is no longer so (a trial "running" is not); the
// same command continues the session, and the next status puts the card right again
function serverGone() {
  if (!status || status.gone) return;
  status.gone = true;
  const was = status.running ? ` Trial ${status.trial} was running at step ${status.step}: it is interrupted, and starts again from its beginning when the session is started again.` : "";
  $("now").textContent = "The session server has stopped." + was;
  $("hold-alert").hidden = true;
  for (const c of ["start", "pause", "resume", "abort"]) $(c).disabled = true;
  $("people").textContent = "";
}

function render() {
  if (status && status.gone) return;
  if (!status) return;
  const s = status;
  let now;
  if (s.phase === null) now = s.done ? "Session complete: every trial and form is stored." : "Nothing left to do.";
  else if (s.phase === "trial") {
    const row = s.schedule.find((r) => r.position === s.trial);
    const what = row.training ? "training" : `${row.condition}, repetition ${row.repetition}`;
    now = `Trial ${s.trial} of ${s.schedule.length} (${what}): `
      + (phase && phase.phase === "trial" ? `running, step ${s.step} of at most ${s.max_steps}, ${s.missed} missed planner deadline(s)`
         : phase && phase.phase === "countdown" ? "starting" : s.planner_ready ? "ready: press Start" : "robot planner warming up\u2026");
  } else now = `Waiting for the participant's ${s.phase} form` + (s.questionnaire_condition ? ` (on ${s.questionnaire_condition})` : "");
  if (s.returned) {   // she quit the study: nothing more to start
    now = `The participant quit the study (${s.returned === "page" ? "on her page" : "returned on the panel"}): `
      + "her finished trials and forms are kept; the analysis leaves her out.";
  }
  $("now").textContent = now;
  // the arm has held for her long enough that her page tells her to step back
  const hold = s.hold || {};
  $("hold-alert").hidden = !(hold.warned || hold.retreating);
  $("hold-alert").textContent = hold.retreating
    ? "The arm has held for the participant too long and is retreating home (the hold limit)."
    : `The arm has held for the participant ${hold.steps} steps: her page asks her to move her hand away from it.`;
  $("notices").innerHTML = "";
  for (const n of s.notices || []) {
    const p = document.createElement("p");
    p.className = "notice";
    p.textContent = n;
    $("notices").appendChild(p);
  }
  $("people").textContent = s.done ? "The participant's page shows the thank-you page."
    : (s.connected ? (s.resuming ? "Participant's page back: the trial goes on in a moment." : "Participant's page connected.")
       : "Participant's page NOT connected (a running trial is paused).")
      + (s.paused ? " Paused by you." : "");
  const running = s.phase === "trial" && phase && phase.phase === "trial";
  $("start").disabled = !(s.phase === "trial" && s.planner_ready && !s.started && !s.running)
    || Boolean(s.returned);
  $("pause").disabled = !running || s.paused;
  $("resume").disabled = !s.paused;
  $("abort").disabled = !running;
  const rows = s.schedule.map((r) => `<tr class="${r.position === s.trial ? "current" : ""}"><td>${r.position}</td><td>${r.training ? "training" : r.condition}</td><td>${r.training ? "" : r.repetition}</td><td>${r.status}</td><td>${r.log}</td></tr>`);
  $("schedule").innerHTML = "<tr><th>#</th><th>condition</th><th>rep.</th><th>status</th><th>log</th></tr>" + rows.join("");
  $("forms").textContent = "Forms stored: " + (s.forms.length ? s.forms.join(", ") : "none yet");
  const f = (v, d = 3) => (v === null || v === undefined ? "" : Number(v).toFixed(d));
  const blank = (v) => (v === null || v === undefined ? "" : v);
  $("results").innerHTML = "<tr><th>#</th><th>condition</th><th>completed</th><th>steps</th><th>messages</th><th>missed deadlines</th><th>decision p99 (s)</th><th>step p50 (s)</th><th>step p99 (s)</th><th>pauses</th><th>key&rarr;screen p50 (ms)</th></tr>"
    + s.results.map((r) => `<tr><td>${r.position}</td><td>${r.training ? "training" : r.condition}</td><td>${r.completed ? "yes" : "no (step limit)"}</td><td>${r.steps}</td><td>${r.n_robot_comm}</td><td>${blank(r.deadline_missed)}</td><td>${f(r.decision_p99_s)}</td><td>${f(r.step_period_p50_s)}</td><td>${f(r.step_period_p99_s)}</td><td>${blank(r.pauses)}</td><td>${f(r.key_to_screen_p50_ms, 0)}</td></tr>`).join("");
  if (!s.results.length) $("results").innerHTML += "<tr><td colspan=11 class=muted>none yet</td></tr>";
}

for (const c of ["start", "pause", "resume", "abort"]) {
  $(c).onclick = () => {
    if (c === "abort" && !confirm("Abort this trial? Its partial log is kept aside and the trial can be started again.")) return;
    send({type: "command", command: c});
  };
}
// a note is "noted" only once the server says it stored it; one that cannot be sent stays in
// the box, and the page says so
let noteId = 0, notePending = null;
$("note").onsubmit = (e) => {
  e.preventDefault();
  const text = $("note-text").value.trim();
  if (!text) return;
  if (!ws || ws.readyState !== 1) {
    $("noted").textContent = "NOT noted: the session server is not reachable; send it again once it is back.";
    return;
  }
  notePending = {id: ++noteId, text};
  send({type: "command", command: "annotate", text, id: notePending.id});
  $("noted").textContent = `sending: ${text}`;
  setTimeout(() => {
    if (notePending && notePending.id === noteId) $("noted").textContent = `NOT noted (no answer from the session server): ${text}`;
  }, 5000);
};
function noted(m) {
  if (!notePending || m.id !== notePending.id) return;
  $("noted").textContent = `noted: ${m.text}`;
  if ($("note-text").value.trim() === notePending.text) $("note-text").value = "";
  notePending = null;
}
connect();
