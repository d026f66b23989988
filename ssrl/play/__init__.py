"""A person as the Leader: `ssrl play` serves a page where someone steers the cart with held
keys and the Follower infers their goal, live. The simulation runs here, in Python
(`session`); the page only draws the state it is sent and sends the person's keys
(`protocol`, `server`). Every session is a run folder, replayable bit for bit (`replay`), with
fluency measures beside success (`fluency`)."""
