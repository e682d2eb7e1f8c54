"""The HTTP API, one router per concern (assembled by service.app.create_app):

    orientation   GET /orientation, GET /stream: the estimate, once and as a live stream
    health        GET /health: liveness and every counter
    control       POST /reset, POST /tare, DELETE /tare: commands to the estimator
    history       GET /history (+ /history/stream, WS /history/ws): the recent past per time bucket (plots)
    replay        GET /replay, POST /replay/...: pause, resume, speed, seek, loop of a replay: source
    push          POST /push/<name>: mounted only when the source accepts pushes
    page          GET /: the live page

``deps`` gives the routes the tracker and the settings (``Depends``); ``models`` and
``errors`` hold the response models and the one error body.
"""
