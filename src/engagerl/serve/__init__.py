"""``engagerl serve``: the online agent behind HTTP + WebSocket, with durable sessions.

A robot whose control code is not in this Python process (NAOqi's Python 2.7, a ROS 2 node,
a Unity scene) drives an :class:`~engagerl.agent.OnlineAgent` over HTTP: create a session,
read its decision, send the reward (or the trial's raw head-yaw samples), get the next
decision. Every acknowledged ``learn`` is on disk before the reply, so a server killed at any
moment and started again on the same ``--state-dir`` continues every session exactly.

* :mod:`engagerl.serve.sessions` -- the durable sessions (no web code);
* :mod:`engagerl.serve.app` -- the routes, the request schemas and the dashboard's WebSocket;
* :mod:`engagerl.serve.cli` -- the ``engagerl serve`` subcommand;
* ``static/`` -- the dashboard page and its vendored chart library (uPlot, MIT).

See ``docs/robot.md``, "Serving the agent". Needs the ``serve`` extra.
"""
