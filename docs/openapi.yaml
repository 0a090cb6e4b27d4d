openapi: 3.0.3
info:
  title: emoface
  version: 0.1.0
  description: |
    Speech in, MetaHuman face animation out (EmoFace, IEEE VR 2024). `emoface serve` runs this API.
    Every error is a JSON body `{"error": "..."}` with a 4xx status for bad requests, 503 when the
    server is at its job or session limit, and 500 only for a fault of the server itself.

    Live streaming is a WebSocket at `GET /v1/stream` (see its description); OpenAPI 3.0 has no way to
    describe the messages, so they are listed there.

    The engine is the weights-free one (`acoustic`) unless the server was started with `--model M`
    (`neural`: the EmoFace network; `/version` says which). Limits (all `emoface serve` flags), each
    answered with the JSON error body: a request head must arrive within the header timeout (408) and
    hold at most 16 KiB (431; a request line of at most 8 KiB, 414; at most 64 header fields, 431);
    open connections (503 past `--max-connections`); body size (413 as soon as `Content-Length` says
    so, before any `100 Continue`); clip length (413 once that much audio has been decoded; an error
    message for a stream); concurrent jobs (a clip takes its slot before its body is read; 503 after
    the queue timeout), the time its body has to arrive (408) and the request timeout (408; the work
    stops, and its slot stays taken until it has); live sessions (503 past what the engine can compute
    in real time on the server's cores, measured at start, or past `--max-sessions`); the idle timeout
    of a live session (only audio counts). Each connection carries one request (`Connection: close`).
paths:
  /health:
    get:
      summary: Liveness check
      responses:
        "200":
          description: The server is up
          content:
            application/json:
              schema: { type: object, properties: { status: { type: string, enum: [ok] } }, required: [status] }
  /ready:
    get:
      summary: Readiness check
      description: >-
        200 while the server takes work; 503 while its engine loads (it listens at once, answering
        /health, /ready and /metrics, and 503 on the other routes) and from SIGTERM on, while it drains
        (`serve --drain-s`: it goes on serving that long, then refuses connections, lets the requests
        in flight finish and ends the live sessions).
      responses:
        "200":
          description: The server takes work
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Readiness" }
        "503":
          description: Loading or draining
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Readiness" }
  /metrics:
    get:
      summary: Prometheus metrics
      description: >-
        Prometheus' text exposition format 0.0.4. emoface_http_requests_total{route,status} and
        emoface_http_request_duration_seconds{route} (a histogram) by route pattern (`none` for a path
        that matched no route and for answers given before routing: a request head over the limits, a
        connection past --max-connections); emoface_jobs_in_use, emoface_sessions_in_use and
        emoface_limit{limit="jobs"|"sessions"}; emoface_audio_seconds_total{kind="clip"|"stream"};
        emoface_engine_info{engine,version} (1); emoface_ready (1 or 0).
      responses:
        "200":
          description: The metrics
          content:
            text/plain:
              schema: { type: string }
  /version:
    get:
      summary: Version and engine
      responses:
        "200":
          description: What this server runs
          content:
            application/json:
              schema:
                type: object
                required: [name, version, engine, fps, controls, live_sessions, session_cost]
                properties:
                  name: { type: string, example: emoface }
                  version: { type: string }
                  engine: { type: string, enum: [acoustic, neural], example: acoustic }
                  fps: { type: integer, example: 60 }
                  controls: { type: integer, example: 174 }
                  live_sessions: { type: integer, description: Live sessions admitted at once, example: 64 }
                  session_cost: { type: number, description: "Cores one real-time session keeps busy, as measured at start (0: not measured)", example: 0.004 }
  /v1/animate:
    post:
      summary: Animate a whole clip
      description: |
        The body is an audio file: WAV, FLAC, MP3 or Ogg Vorbis at any sample rate. The response is
        T = floor(seconds * 60) frames of the 174 MetaHuman face-board controls, post-processed
        (Savitzky-Golay smoothing, blinks, gaze) unless switched off.
      parameters:
        - { name: emotion, in: query, schema: { type: string, example: "happy:0.6" }, description: "angry, disgust, fear, happy, neutral, sad, surprise or an id 0-6, optionally :intensity (0-1). Default neutral." }
        - { name: timeline, in: query, schema: { type: string, example: "0:neutral,1.5:happy:0.8" }, description: "time:emotion[:intensity] keys; not with emotion." }
        - { name: transition, in: query, schema: { type: number, minimum: 0, default: 0.5 }, description: Fade between timeline keys in seconds }
        - { name: format, in: query, schema: { type: string, enum: [json, csv, txt], default: json } }
        - { name: seed, in: query, schema: { type: integer, minimum: 0, default: 0 }, description: Seed of blinks and gaze }
        - { name: smooth, in: query, schema: { type: boolean, default: true } }
        - { name: blink, in: query, schema: { type: boolean, default: true } }
        - { name: gaze, in: query, schema: { type: boolean, default: true } }
      requestBody:
        required: true
        content:
          application/octet-stream: { schema: { type: string, format: binary } }
          audio/*: { schema: { type: string, format: binary } }
      responses:
        "200":
          description: The animation
          headers:
            Emoface-Warning:
              description: Set when the file holds less audio than its header declares (it was probably cut short)
              schema: { type: string }
          content:
            application/json:
              schema:
                type: object
                required: [fps, controls, frames]
                properties:
                  fps: { type: integer, example: 60 }
                  controls: { type: array, items: { type: string }, minItems: 174, maxItems: 174 }
                  frames: { type: array, items: { type: array, items: { type: number }, minItems: 174, maxItems: 174 } }
            text/csv: { schema: { type: string }, example: "time,CTRL_C_eye-translateX,..." }
            text/plain: { schema: { type: string }, example: "0.000000,0.000000,..." }
        "400": { $ref: "#/components/responses/Error" }
        "405": { $ref: "#/components/responses/Error" }
        "408": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "414": { $ref: "#/components/responses/Error" }
        "422": { $ref: "#/components/responses/Error" }
        "431": { $ref: "#/components/responses/Error" }
        "503": { $ref: "#/components/responses/Error" }
  /v1/stream:
    get:
      summary: Live animation over WebSocket
      description: |
        Upgrade to a WebSocket. Query: emotion, transition, seed, smooth, blink, gaze as above,
        `encoding` = `s16` (default) or `f32` for the audio, and `rate`, its sample rate (default 16000;
        other rates are resampled to 16 kHz as they arrive, adding 24 ms at 48 kHz to the latency).
        - Server first: `{"type":"ready","fps":60,"sample_rate":16000,"controls":174,"latency_s":0.166}`
          (`sample_rate` is the rate the session takes; `latency_s` its algorithmic latency: resampling,
          the engine's look-ahead or hop, and the smoothing window).
        - Client binary messages: mono little-endian PCM at `rate` in the chosen encoding, chunks of any size.
        - Client text messages: `{"type":"emotion","emotion":"sad:0.5"}` fades to a new emotion from the
          next frame; `{"type":"end"}` flushes the remaining frames.
        - Server text messages: `{"type":"frames","first":N,"frames":[[174 numbers],...]}` as frames become
          final; after `end`, `{"type":"end","frames":T}`; on a problem `{"type":"error","error":"..."}`
          and the close. A session that sends no audio for the idle timeout is closed (pings, empty
          messages and controls do not count). A message holds at most 1 MiB.
        - Every session ends with a close handshake: the server sends its close frame after its last
          message and reads on until the client's close (5 s at most), so that messages still in
          flight from the client do not reset the connection under the last frames.
        - When the server shuts down (at the end of its drain after SIGTERM, or at Ctrl-C) each
          session ends as if the client had sent `end`: its last frames, then
          `{"type":"end","frames":T,"reason":"the server is shutting down"}` and close code 1001
          (going away); a client goes on with another server. A session is an open connection
          (`--max-connections`) for as long as it lasts.
        With the weights-free engine and 16 kHz audio the frames equal those of POST /v1/animate on the
        same audio and settings; other rates use a shorter resampling filter than whole files do, and
        the neural engine runs on windows (see the README for both distances).
      parameters:
        - { name: emotion, in: query, schema: { type: string } }
        - { name: transition, in: query, schema: { type: number } }
        - { name: encoding, in: query, schema: { type: string, enum: [s16, f32], default: s16 } }
        - { name: rate, in: query, schema: { type: integer, minimum: 1000, maximum: 768000, default: 16000 }, description: Sample rate of the audio in Hz }
        - { name: seed, in: query, schema: { type: integer } }
        - { name: smooth, in: query, schema: { type: boolean } }
        - { name: blink, in: query, schema: { type: boolean } }
        - { name: gaze, in: query, schema: { type: boolean } }
      responses:
        "101": { description: Switching to the WebSocket protocol }
        "400": { $ref: "#/components/responses/Error" }
        "503": { $ref: "#/components/responses/Error" }
components:
  schemas:
    Readiness:
      type: object
      required: [ready, stage]
      properties:
        ready: { type: boolean }
        stage: { type: string, enum: [loading, ready, draining] }
  responses:
    Error:
      description: A problem with the request, or the server at a limit
      content:
        application/json:
          schema: { type: object, required: [error], properties: { error: { type: string } } }
