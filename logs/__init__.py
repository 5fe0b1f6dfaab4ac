"""Flight logs and reports: MCAP recording, reading, replay, and figures."""
