"""A session with a person in a browser (`commplan-study session ... --human browser`).

- `server`: the ASGI app (Starlette on uvicorn, websockets): the participant's page and the
  experimenter's, token-checked, one participant connection at a time;
- `planner_process`: the robot's planner in its own process, under the step's deadline;
- `session`: the session as the paper ran it, driven from the study manifest.

The human source that turns her keys into a_H and a_HC each step is `domains.kitchen.live.LiveHuman`;
`humans.channel.Channel` is what her page and the trial loop share (keys, pause, abort, start).
"""

# where a session listens unless told otherwise: this machine only (`--host`, `--port`)
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
