"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
let ws = null, config = null, phase = null, status = null;

function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }
function connect() {
  ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/experimenter?token=${encodeURIComponent(token)}`);
  ws.onopen = () => { $("conn").textContent = "connected to the session"; };
  ws.onclose = () => { $("conn").textContent = "session server not reachable (stopped?) \u2014 retrying"; setTimeout(connect, 2000); };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "config") { config = m; $("pid").textContent = m.participant; }
    else if (m.type === "phase") { phase = m; render(); }
    else if (m.type === "status") { status = m; render(); }
    else if (m.type === "state" && config) {
      drawKitchen($("kitchen"), config, m);
      if (m.message_text) $("robot-said").textContent = `step ${m.step}: robot said \u201c${m.message_text}\u201d`;
      if (m.utterance) $("robot-said").textContent = `step ${m.step}: participant said \u201cI am going to ${m.utterance}\u201d`;
      if (status) { status.step = m.step; status.missed = m.missed; render(); }
    }
  };
}

function render() {
  if (!status) return;
  const s = status;
  let now;
  if (s.phase === null) now = "Session complete.";
  else if (s.phase === "trial") {
    const row = s.schedule.find((r) => r.position === s.trial);
    const what = row.training ? "training" : `${row.condition}, repetition ${row.repetition}`;
    now = `Trial ${s.trial} of ${s.schedule.length} (${what}): `
      + (phase && phase.phase === "trial" ? `running, step ${s.step} of at most ${s.max_steps}, ${s.missed} missed planner deadline(s)`
         : phase && phase.phase === "countdown" ? "starting" : s.planner_ready ? "ready: press Start" : "robot planner warming up\u2026");
  } else now = `Waiting for the participant's ${s.phase} form` + (s.questionnaire_condition ? ` (on ${s.questionnaire_condition})` : "");
  $("now").textContent = now;
  $("people").textContent = (s.connected ? "Participant's page connected." : "Participant's page NOT connected (a running trial is paused).")
    + (s.paused ? " Paused by you." : "");
  const running = s.phase === "trial" && phase && phase.phase === "trial";
  $("start").disabled = !(s.phase === "trial" && s.planner_ready && !s.started);
  $("pause").disabled = !running || s.paused;
  $("resume").disabled = !s.paused;
  $("abort").disabled = !running;
  const rows = s.schedule.map((r) => `<tr class="${r.position === s.trial ? "current" : ""}"><td>${r.position}</td><td>${r.training ? "training" : r.condition}</td><td>${r.training ? "" : r.repetition}</td><td>${r.status}</td><td>${r.log}</td></tr>`);
  $("schedule").innerHTML = "<tr><th>#</th><th>condition</th><th>rep.</th><th>status</th><th>log</th></tr>" + rows.join("");
  $("forms").textContent = "Forms stored: " + (s.forms.length ? s.forms.join(", ") : "none yet");
  const f = (v, d = 3) => (v === null || v === undefined ? "" : Number(v).toFixed(d));
  $("results").innerHTML = "<tr><th>#</th><th>condition</th><th>completed</th><th>steps</th><th>messages</th><th>missed</th><th>decision p99 (s)</th><th>step p99 (s)</th></tr>"
    + s.results.map((r) => `<tr><td>${r.position}</td><td>${r.condition}</td><td>${r.completed}</td><td>${r.steps}</td><td>${r.n_robot_comm}</td><td>${r.deadline_missed}</td><td>${f(r.decision_p99_s)}</td><td>${f(r.step_period_p99_s)}</td></tr>`).join("");
}

for (const c of ["start", "pause", "resume", "abort"]) {
  $(c).onclick = () => {
    if (c === "abort" && !confirm("Abort this trial? Its partial log is kept aside and the trial can be started again.")) return;
    send({type: "command", command: c});
  };
}
$("note").onsubmit = (e) => {
  e.preventDefault();
  const text = $("note-text").value.trim();
  if (!text) return;
  send({type: "command", command: "annotate", text});
  $("noted").textContent = `noted: ${text}`;
  $("note-text").value = "";
};
connect();
