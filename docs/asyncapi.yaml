asyncapi: 3.0.0
# A session's WebSocket (docs/PROTOCOL.md, "WebSocket"): what fluorod receives (control
# messages, JSON text, and the binary FLDP point update) and what it sends (JSON events and
# binary frames). tests/conformance/validate.mjs checks every recorded event and frame header
# against the schemas here; objects are closed (additionalProperties: false). The schemas the
# REST side shares (Session, Device, the settings) are in docs/openapi.yaml.
info:
  title: fluorod session WebSocket
  version: '1'  # protocol::kVersion (protocol/include/fluoro/protocol/messages.h)
  description: |
    One WebSocket per client and session, opened by `GET /v1/sessions/{id}/ws` (docs/openapi.yaml).
    This document describes **fluorod**: it *receives* control messages and *sends* events and
    frames.

    **Controls** (client to server) are one JSON text message each with `type` (string) and
    `seq` (a non-negative integer, echoed as `last_seq` in the frames that reflect it and in the
    `ack`). The whole message is validated before anything is applied: unknown fields, wrong
    types, non-finite or out-of-range numbers are refused with an `error` event naming the field
    and carrying the message's `seq` when it had a readable one; the connection and the session
    stay up. Controls between ticks coalesce: a tick renders the latest state.

    **Limits** the server enforces (`x-fluoro-limits` below has them as numbers):
    - a control's text at most 64 KiB (`devices` and `device_points`: 1 MiB), else an `error`
      event (field "");
    - a message over 1 MiB closes the connection (the WebSocket's own limit);
    - at most `--max-controls-per-s` (default 1000) messages a second per connection, text and
      binary together: the rest of that second's are dropped, with one `busy` error event;
    - at most two injections being prepared a session (a third: `busy`), 8 overlapping boluses,
      2 injection sites a session, 64 echoes kept;
    - at most `--max-session-connections` (default 8) WebSocket and MJPEG subscribers a session:
      past that the upgrade completes, then a `busy` error event and a close frame;
    - a connection holds at most 1 MiB of unsent events (the oldest are dropped) and two frames
      (the one being written and the newest; a newer one replaces it: `frames_dropped`);
    - a write that does not finish in 20 s closes the socket.

    The only binary message a client may send is the FLDP point update; any other binary
    message is refused (field `magic`). The C++ client's `recreated` event is its own (it never
    comes from the server).
defaultContentType: application/json

servers:
  local:
    host: 127.0.0.1:8080
    protocol: ws
    description: A local fluorod (`wss` with `--tls-cert`/`--tls-key`, on the same port).
    security:
      - $ref: '#/components/securitySchemes/bearer'
      - $ref: '#/components/securitySchemes/tokenQuery'

channels:
  session:
    address: /v1/sessions/{id}/ws
    title: A session's control and frame stream
    description: |
      The first event after the upgrade is `state`. Then an `ack` or an `error` answers each
      control; `injection` goes to every connection of the session when an injection is accepted;
      each frame (binary) follows its `motion` event when the patient breathes or the heart beats,
      then its `tips` event when the session has devices; `closing` and a
      close frame end it (deleted, idle, server shutting down).
    x-fluoro-limits:
      max_control_bytes: 65536
      max_device_control_bytes: 1048576
      max_message_bytes: 1048576
      default_max_controls_per_s: 1000
      default_max_session_connections: 8
      max_queued_event_bytes: 1048576
      max_injections_preparing: 2
      max_overlapping_boluses: 8
      max_injection_echoes: 64
      write_timeout_s: 20
    parameters:
      id:
        description: The session id (`s` and 32 hex digits, after `NODE-` with `--node-id`).
    bindings:
      ws:
        method: GET
        query:
          type: object
          properties:
            token:
              type: string
              description: The bearer token, for browsers (which cannot set a WebSocket's headers).
        bindingVersion: 0.1.0
    messages:
      pose: {$ref: '#/components/messages/pose'}
      detector: {$ref: '#/components/messages/detector'}
      pedal: {$ref: '#/components/messages/pedal'}
      record: {$ref: '#/components/messages/record'}
      motion: {$ref: '#/components/messages/motion'}
      inject: {$ref: '#/components/messages/inject'}
      beam: {$ref: '#/components/messages/beam'}
      effects: {$ref: '#/components/messages/effects'}
      subtraction: {$ref: '#/components/messages/subtraction'}
      mask: {$ref: '#/components/messages/mask'}
      keyframe: {$ref: '#/components/messages/keyframe'}
      frame_rate: {$ref: '#/components/messages/frame_rate'}
      format: {$ref: '#/components/messages/format'}
      devices: {$ref: '#/components/messages/devices'}
      device_points: {$ref: '#/components/messages/device_points'}
      fldp: {$ref: '#/components/messages/fldp'}
      state: {$ref: '#/components/messages/state'}
      ack: {$ref: '#/components/messages/ack'}
      error: {$ref: '#/components/messages/error'}
      injection: {$ref: '#/components/messages/injection'}
      tips: {$ref: '#/components/messages/tips'}
      motion_signals: {$ref: '#/components/messages/motion_signals'}
      closing: {$ref: '#/components/messages/closing'}
      frame: {$ref: '#/components/messages/frame'}

operations:
  receiveControl:
    action: receive
    title: Controls from the client
    summary: fluorod receives control messages (JSON text) and FLDP point updates (binary).
    channel: {$ref: '#/channels/session'}
    messages:
      - $ref: '#/channels/session/messages/pose'
      - $ref: '#/channels/session/messages/detector'
      - $ref: '#/channels/session/messages/pedal'
      - $ref: '#/channels/session/messages/record'
      - $ref: '#/channels/session/messages/motion'
      - $ref: '#/channels/session/messages/inject'
      - $ref: '#/channels/session/messages/beam'
      - $ref: '#/channels/session/messages/effects'
      - $ref: '#/channels/session/messages/subtraction'
      - $ref: '#/channels/session/messages/mask'
      - $ref: '#/channels/session/messages/keyframe'
      - $ref: '#/channels/session/messages/frame_rate'
      - $ref: '#/channels/session/messages/format'
      - $ref: '#/channels/session/messages/devices'
      - $ref: '#/channels/session/messages/device_points'
      - $ref: '#/channels/session/messages/fldp'
  sendEvent:
    action: send
    title: Events to the client
    summary: fluorod sends JSON events.
    channel: {$ref: '#/channels/session'}
    messages:
      - $ref: '#/channels/session/messages/state'
      - $ref: '#/channels/session/messages/ack'
      - $ref: '#/channels/session/messages/error'
      - $ref: '#/channels/session/messages/injection'
      - $ref: '#/channels/session/messages/tips'
      - $ref: '#/channels/session/messages/motion_signals'
      - $ref: '#/channels/session/messages/closing'
  sendFrame:
    action: send
    title: Frames to the client
    summary: fluorod sends each frame as one binary message, a 152-byte header and the payload.
    channel: {$ref: '#/channels/session'}
    messages:
      - $ref: '#/channels/session/messages/frame'

components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: '`Authorization: Bearer TOKEN` on the upgrade (with `--auth-token-file`; an open server needs none).'
    tokenQuery:
      type: httpApiKey
      name: token
      in: query
      description: '`?token=TOKEN` on the upgrade, for browsers.'

  messages:
    # ---- Controls (client -> server) ----
    pose:
      name: pose
      title: Move the C-arm
      summary: Each field optional; an absent field keeps its value. SOD < SID is checked on the merged pose.
      contentType: application/json
      payload: {$ref: '#/components/schemas/PoseControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: pose, seq: 1, primary_deg: 30, secondary_deg: -10, table_mm: [0, 0, 20]}
    detector:
      name: detector
      title: The detector's size and pixels
      contentType: application/json
      payload: {$ref: '#/components/schemas/DetectorControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: detector, seq: 2, cols: 256, rows: 256}
    pedal:
      name: pedal
      title: The foot pedal (frames only while it is down in `pedal` stream mode)
      contentType: application/json
      payload: {$ref: '#/components/schemas/PedalControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: pedal, seq: 3, 'on': true}
    record:
      name: record
      title: Recording on or off (each pedal-down sequence becomes a run, GET /v1/sessions/{id}/runs)
      contentType: application/json
      payload: {$ref: '#/components/schemas/RecordControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: record, seq: 4, 'on': true}
    motion:
      name: motion
      title: Breathing and the heartbeat (docs/PHYSICS.md, "Patient motion")
      contentType: application/json
      payload: {$ref: '#/components/schemas/MotionControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: motion, seq: 4, respiration: {'on': true, period_s: 4, amplitude_mm: 12}, cardiac: {'on': true, rate_bpm: 70}}
        - payload: {type: motion, seq: 9, respiration: {hold: true}}
    inject:
      name: inject
      title: Inject contrast
      summary: |
        At a tip (`tip_mm`) or through a catheter (`device`), and/or into a vessel (`label`).
        Needs method raymarch. Accepted: an `injection` event to every connection and an `ack`.
      contentType: application/json
      payload: {$ref: '#/components/schemas/InjectControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: inject, seq: 4, label: 1, rate_ml_s: 4, duration_s: 2}
    beam:
      name: beam
      title: The X-ray tube
      contentType: application/json
      payload: {$ref: '#/components/schemas/BeamControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: beam, seq: 5, kvp: 90, abc: true}
    effects:
      name: effects
      title: The detector-side effects
      contentType: application/json
      payload: {$ref: '#/components/schemas/EffectsControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: effects, seq: 6, noise: true, collimation: [0.1, 0.1, 0, 0]}
    subtraction:
      name: subtraction
      title: DSA or roadmap
      contentType: application/json
      payload: {$ref: '#/components/schemas/SubtractionControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: subtraction, seq: 7, mode: dsa}
    mask:
      name: mask
      title: Capture a new subtraction mask from the next frame
      contentType: application/json
      payload: {$ref: '#/components/schemas/MaskControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: mask, seq: 8}
    keyframe:
      name: keyframe
      title: The next h264 frame an IDR
      summary: For a decoder that lost its reference. Requests coalesce; at most one forced IDR a quarter of a second.
      contentType: application/json
      payload: {$ref: '#/components/schemas/KeyframeControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: keyframe, seq: 9}
    frame_rate:
      name: frame_rate
      title: The frame rate (the tick grid restarts at it)
      contentType: application/json
      payload: {$ref: '#/components/schemas/FrameRateControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: frame_rate, seq: 9, fps: 15}
    format:
      name: format
      title: The frames' pixel format
      contentType: application/json
      payload: {$ref: '#/components/schemas/FormatControl'}
      x-fluoro-max-bytes: 65536
      examples:
        - payload: {type: format, seq: 10, format: raw16}
    devices:
      name: devices
      title: The whole device set, replacing the last (`[]` removes all)
      contentType: application/json
      payload: {$ref: '#/components/schemas/DevicesControl'}
      x-fluoro-max-bytes: 1048576
      examples:
        - payload:
            type: devices
            seq: 11
            devices:
              - {id: wire, kind: guidewire, diameter_mm: 0.89, points: [[0, -50, -100], [0, -50, -60], [0, -45, -20]]}
    device_points:
      name: device_points
      title: One device's new points (the rest of it kept); FLDP is its binary twin
      contentType: application/json
      payload: {$ref: '#/components/schemas/DevicePointsControl'}
      x-fluoro-max-bytes: 1048576
      examples:
        - payload: {type: device_points, seq: 12, id: wire, points: [[0, -50, -100], [0, -50, -55]]}
    fldp:
      name: fldp
      title: FLDP, the binary point update
      summary: A `device_points` control as one binary message, little-endian. A trainer should send its point updates as FLDP.
      description: |
        | offset | size | field |
        | --- | --- | --- |
        | 0 | 4 | magic `FLDP` |
        | 4 | 2 | version, 1 |
        | 6 | 1 | id length n (1-32) |
        | 7 | 1 | reserved, 0 |
        | 8 | 8 | `seq` (u64), echoed as frames' `last_seq` like any control's |
        | 16 | 4 | point count k (2-4096) |
        | 20 | n | id bytes (`A-Z a-z 0-9 _ . -`) |
        | 20 + n | pad | zeros to a multiple of 4 |
        | ... | 12 k | k points, 3 float32 each (x, y, z LPS mm) |

        The message is exactly that long. Refusals name `""` (shorter than the 20-byte header),
        `magic`, `version`, `id` (length, characters, non-zero padding, or running past the end),
        `reserved`, `count` (out of range, or a length that does not match it) or `points[k]`;
        the error event carries the header's `seq` when the magic was right.
      contentType: application/octet-stream
      headers: {$ref: '#/components/schemas/FldpHeader'}
      payload:
        type: string
        format: binary
        description: The id, its padding and the points (the header's layout, below).
      x-fluoro-max-bytes: 1048576
      x-fluoro-layout:
        size: 20
        fields:
          - {offset: 0, size: 4, type: 'char[4]', field: magic}
          - {offset: 4, size: 2, type: u16, field: version}
          - {offset: 6, size: 1, type: u8, field: id_length}
          - {offset: 7, size: 1, type: u8, field: reserved}
          - {offset: 8, size: 8, type: u64, field: seq}
          - {offset: 16, size: 4, type: u32, field: count}

    # ---- Events (server -> client) ----
    state:
      name: state
      title: The session, when the WebSocket opens
      contentType: application/json
      payload: {$ref: '#/components/schemas/StateEvent'}
    ack:
      name: ack
      title: A control was applied
      contentType: application/json
      payload: {$ref: '#/components/schemas/AckEvent'}
      examples:
        - payload: {type: ack, seq: 1, applied: pose}
    error:
      name: error
      title: A control was refused (or a render failed)
      contentType: application/json
      payload: {$ref: '#/components/schemas/ErrorEvent'}
      examples:
        - payload: {type: error, seq: 1, code: bad_request, field: primary_deg, message: 'primary_deg: out of range ([-180.000000, 180.000000])'}
    injection:
      name: injection
      title: An injection was accepted (to every connection of the session)
      contentType: application/json
      payload: {$ref: './openapi.yaml#/components/schemas/InjectionEcho'}
    tips:
      name: tips
      title: Each device's tip in the next frame's pixels
      summary: Sent just before each frame of a session with devices, never apart from it (a frame replaced unsent takes its event with it).
      contentType: application/json
      payload: {$ref: '#/components/schemas/TipsEvent'}
      examples:
        - payload: {type: tips, frame: 17, seq: 12, tips: [{id: wire, px: [255.5, 240.25]}]}
    motion_signals:
      name: motion
      title: The breathing and cardiac signals of the next frame
      summary: Sent just before each frame of a session whose patient breathes or whose heart beats (before its tips), never apart from it; a trainer gates on it.
      contentType: application/json
      payload: {$ref: '#/components/schemas/MotionEvent'}
      examples:
        - payload: {type: motion, frame: 40, seq: 4, t_us: 81234567, breathing: {phase: 0.37, signal: 0.69, hold: false}, cardiac: {phase: 0.12, signal: 0.28, r_waves_us: [81200000]}}
    closing:
      name: closing
      title: The session ends (deleted, idle, server shutting down); a close frame follows
      contentType: application/json
      payload: {$ref: '#/components/schemas/ClosingEvent'}
      examples:
        - payload: {type: closing, message: deleted}

    # ---- Frames (server -> client, binary) ----
    frame:
      name: frame
      title: One frame
      summary: A 152-byte little-endian header (decoded in `headers`), then `payload_bytes` of payload.
      description: |
        | offset | type | field |
        | --- | --- | --- |
        | 0 | char[4] | magic `FLRO` |
        | 4 | u16 | protocol version (1) |
        | 6 | u16 | pixel format: 1 jpeg, 2 png16, 3 raw16, 4 float32, 5 h264 |
        | 8 | u64 | frame number in the session (gaps: frames replaced unsent) |
        | 16 | u64 | capture time: server steady clock, us, when the render finished |
        | 24 | u64 | `last_seq`: the last control message this frame reflects |
        | 32 | u32 | render time, us |
        | 36 | u32 | encode time, us |
        | 40 | u32 | width |
        | 44 | u32 | height |
        | 48 | u32 | payload bytes |
        | 52 | u32 | flags: bit 0 a key frame (h264: an IDR); the other bits 0 |
        | 56 | f64[12] | projection matrix, 3x4 row-major, LPS mm to pixel (docs/GEOMETRY.md) |

        Payloads: `jpeg` an 8-bit grey display image; `png16` a 16-bit grey display PNG; `raw16`
        the 16-bit display image, little-endian, row-major (2 bytes a pixel); `float32` the line
        integrals p after the detector effects (and the subtraction), little-endian, row-major
        (4 bytes a pixel); `h264` one Annex-B access unit of the session's H.264 stream (an IDR,
        flagged, begins with its SPS and PPS; pictures are padded to even sizes, crop to width x
        height). The display image is log-windowed per frame.
      contentType: application/octet-stream
      headers: {$ref: '#/components/schemas/FrameHeader'}
      payload:
        type: string
        format: binary
        description: '`payload_bytes` bytes in the header''s pixel format.'
      x-fluoro-layout:
        size: 152
        fields:
          - {offset: 0, size: 4, type: 'char[4]', field: magic}
          - {offset: 4, size: 2, type: u16, field: version}
          - {offset: 6, size: 2, type: u16, field: format}
          - {offset: 8, size: 8, type: u64, field: frame}
          - {offset: 16, size: 8, type: u64, field: capture_us}
          - {offset: 24, size: 8, type: u64, field: last_seq}
          - {offset: 32, size: 4, type: u32, field: render_us}
          - {offset: 36, size: 4, type: u32, field: encode_us}
          - {offset: 40, size: 4, type: u32, field: width}
          - {offset: 44, size: 4, type: u32, field: height}
          - {offset: 48, size: 4, type: u32, field: payload_bytes}
          - {offset: 52, size: 4, type: u32, field: flags}
          - {offset: 56, size: 96, type: 'f64[12]', field: projection}
      x-fluoro-bytes-per-pixel: {raw16: 2, float32: 4}

  schemas:
    Seq:
      description: The client's sequence number (u64).
      type: integer
      minimum: 0
      maximum: 18446744073709551615
    ControlType:
      type: string
      enum: [pose, detector, pedal, inject, frame_rate, format, beam, effects, subtraction, mask, keyframe,
             devices, device_points, record, motion]

    # ---- Controls ----
    PoseControl:
      type: object
      additionalProperties: false
      required: [type, seq]
      properties:
        type: {type: string, const: pose}
        seq: {$ref: '#/components/schemas/Seq'}
        primary_deg: {$ref: './openapi.yaml#/components/schemas/PoseSetting/properties/primary_deg'}
        secondary_deg: {$ref: './openapi.yaml#/components/schemas/PoseSetting/properties/secondary_deg'}
        sid_mm: {$ref: './openapi.yaml#/components/schemas/PoseSetting/properties/sid_mm'}
        sod_mm: {$ref: './openapi.yaml#/components/schemas/PoseSetting/properties/sod_mm'}
        table_mm: {$ref: './openapi.yaml#/components/schemas/PoseSetting/properties/table_mm'}
    DetectorControl:
      type: object
      additionalProperties: false
      required: [type, seq]
      properties:
        type: {type: string, const: detector}
        seq: {$ref: '#/components/schemas/Seq'}
        width_mm: {$ref: './openapi.yaml#/components/schemas/DetectorSetting/properties/width_mm'}
        height_mm: {$ref: './openapi.yaml#/components/schemas/DetectorSetting/properties/height_mm'}
        cols: {$ref: './openapi.yaml#/components/schemas/DetectorSetting/properties/cols'}
        rows: {$ref: './openapi.yaml#/components/schemas/DetectorSetting/properties/rows'}
    PedalControl:
      type: object
      additionalProperties: false
      required: [type, seq, 'on']
      properties:
        type: {type: string, const: pedal}
        seq: {$ref: '#/components/schemas/Seq'}
        'on': {type: boolean}
    RecordControl:
      type: object
      additionalProperties: false
      required: [type, seq, 'on']
      properties:
        type: {type: string, const: record}
        seq: {$ref: '#/components/schemas/Seq'}
        'on': {type: boolean}
    MotionControl:
      type: object
      additionalProperties: false
      required: [type, seq]
      properties:
        type: {type: string, const: motion}
        seq: {$ref: '#/components/schemas/Seq'}
        respiration: {$ref: './openapi.yaml#/components/schemas/MotionSetting/properties/respiration'}
        cardiac: {$ref: './openapi.yaml#/components/schemas/MotionSetting/properties/cardiac'}
    InjectControl:
      description: Rate, duration and a tip (`tip_mm` or `device`) or a label required; `device` and `tip_mm` not both.
      type: object
      additionalProperties: false
      required: [type, seq, rate_ml_s, duration_s]
      properties:
        type: {type: string, const: inject}
        seq: {$ref: '#/components/schemas/Seq'}
        label: {type: integer, minimum: 1, maximum: 255, description: One of the volume's labels.}
        tip_mm:
          description: The catheter tip, LPS mm; must lie in a vessel (in `label`'s when both are given).
          type: array
          items: {type: number, minimum: -5000, maximum: 5000}
          minItems: 3
          maxItems: 3
        device: {$ref: './openapi.yaml#/components/schemas/DeviceId', description: A catheter of the session's devices.}
        rate_ml_s: {type: number, exclusiveMinimum: 0, maximum: 50}
        duration_s: {type: number, exclusiveMinimum: 0, maximum: 60}
        concentration_mg_ml: {type: number, exclusiveMinimum: 0, maximum: 400, default: 300}
        blood_flow_ml_s: {type: number, exclusiveMinimum: 0, maximum: 500, description: 'The flow it mixes into (default the vessel''s resting flow; 20 where not known).'}
      anyOf:
        - {type: object, required: [label]}
        - {type: object, required: [tip_mm]}
        - {type: object, required: [device]}
      not: {type: object, required: [device, tip_mm]}
    BeamControl:
      type: object
      additionalProperties: false
      required: [type, seq]
      properties:
        type: {type: string, const: beam}
        seq: {$ref: '#/components/schemas/Seq'}
        kvp: {$ref: './openapi.yaml#/components/schemas/BeamSetting/properties/kvp'}
        ma: {$ref: './openapi.yaml#/components/schemas/BeamSetting/properties/ma'}
        pulse_ms: {$ref: './openapi.yaml#/components/schemas/BeamSetting/properties/pulse_ms'}
        al_mm: {$ref: './openapi.yaml#/components/schemas/BeamSetting/properties/al_mm'}
        cu_mm: {$ref: './openapi.yaml#/components/schemas/BeamSetting/properties/cu_mm'}
        polychromatic: {type: boolean}
        abc: {type: boolean}
    EffectsControl:
      type: object
      additionalProperties: false
      required: [type, seq]
      properties:
        type: {type: string, const: effects}
        seq: {$ref: '#/components/schemas/Seq'}
        noise: {type: boolean}
        blur_px: {$ref: './openapi.yaml#/components/schemas/EffectsSetting/properties/blur_px'}
        scatter_spr: {$ref: './openapi.yaml#/components/schemas/EffectsSetting/properties/scatter_spr'}
        scatter: {type: boolean}
        grid: {type: boolean}
        collimation: {$ref: './openapi.yaml#/components/schemas/EffectsSetting/properties/collimation'}
        temporal_filter: {$ref: './openapi.yaml#/components/schemas/EffectsSetting/properties/temporal_filter'}
        noise_seed: {$ref: './openapi.yaml#/components/schemas/EffectsSetting/properties/noise_seed'}
    SubtractionControl:
      type: object
      additionalProperties: false
      required: [type, seq, mode]
      properties:
        type: {type: string, const: subtraction}
        seq: {$ref: '#/components/schemas/Seq'}
        mode: {$ref: './openapi.yaml#/components/schemas/SubtractionMode'}
    MaskControl:
      type: object
      additionalProperties: false
      required: [type, seq]
      properties:
        type: {type: string, const: mask}
        seq: {$ref: '#/components/schemas/Seq'}
    KeyframeControl:
      type: object
      additionalProperties: false
      required: [type, seq]
      properties:
        type: {type: string, const: keyframe}
        seq: {$ref: '#/components/schemas/Seq'}
    FrameRateControl:
      type: object
      additionalProperties: false
      required: [type, seq, fps]
      properties:
        type: {type: string, const: frame_rate}
        seq: {$ref: '#/components/schemas/Seq'}
        fps: {type: number, minimum: 1, maximum: 60}
    FormatControl:
      type: object
      additionalProperties: false
      required: [type, seq, format]
      properties:
        type: {type: string, const: format}
        seq: {$ref: '#/components/schemas/Seq'}
        format: {$ref: './openapi.yaml#/components/schemas/PixelFormat'}
    DevicesControl:
      type: object
      additionalProperties: false
      required: [type, seq, devices]
      properties:
        type: {type: string, const: devices}
        seq: {$ref: '#/components/schemas/Seq'}
        devices: {$ref: './openapi.yaml#/components/schemas/DeviceSet'}
    DevicePointsControl:
      description: The same point rules as `devices`, the bend rule against that device's radius; an unknown id is refused (field `id`).
      type: object
      additionalProperties: false
      required: [type, seq, id, points]
      properties:
        type: {type: string, const: device_points}
        seq: {$ref: '#/components/schemas/Seq'}
        id: {$ref: './openapi.yaml#/components/schemas/DeviceId'}
        points: {$ref: './openapi.yaml#/components/schemas/DevicePoints'}
    FldpHeader:
      description: The FLDP message's 20-byte header, decoded.
      type: object
      additionalProperties: false
      required: [magic, version, id_length, reserved, seq, count]
      properties:
        magic: {type: string, const: FLDP}
        version: {type: integer, const: 1}
        id_length: {type: integer, minimum: 1, maximum: 32}
        reserved: {type: integer, const: 0}
        seq: {$ref: '#/components/schemas/Seq'}
        count: {type: integer, minimum: 2, maximum: 4096}

    # ---- Events ----
    StateEvent:
      type: object
      additionalProperties: false
      required: [type, session]
      properties:
        type: {type: string, const: state}
        session: {$ref: './openapi.yaml#/components/schemas/Session'}
    AckEvent:
      type: object
      additionalProperties: false
      required: [type, seq, applied]
      properties:
        type: {type: string, const: ack}
        seq: {$ref: '#/components/schemas/Seq'}
        applied: {$ref: '#/components/schemas/ControlType'}
    ErrorEvent:
      description: A refused control (`bad_request`, `busy`), a render or control that failed (`internal`). `seq` when the message had a readable one.
      type: object
      additionalProperties: false
      required: [type, code, field, message]
      properties:
        type: {type: string, const: error}
        seq: {$ref: '#/components/schemas/Seq'}
        code: {type: string, enum: [bad_request, busy, internal]}
        field:
          description: The offending field as a path (`devices[1].points[17]`, `magic`), or "" for the whole message.
          type: string
        message: {type: string, minLength: 1}
    TipsEvent:
      type: object
      additionalProperties: false
      required: [type, frame, seq, tips]
      properties:
        type: {type: string, const: tips}
        frame: {type: integer, minimum: 1, description: The frame it goes with (the header's frame number).}
        seq: {$ref: '#/components/schemas/Seq', description: The frame's last_seq.}
        tips:
          type: array
          minItems: 1
          maxItems: 16
          items:
            type: object
            additionalProperties: false
            required: [id, px]
            properties:
              id: {$ref: './openapi.yaml#/components/schemas/DeviceId'}
              px:
                description: The tip (the device's last point) projected with the frame's own matrix; continuous pixel coordinates whose integers are pixel centres.
                type: array
                items: {type: number}
                minItems: 2
                maxItems: 2
    MotionEvent:
      type: object
      additionalProperties: false
      required: [type, frame, seq, t_us]
      properties:
        type: {type: string, const: motion}
        frame: {type: integer, minimum: 1, description: The frame it goes with (the header's frame number).}
        seq: {$ref: '#/components/schemas/Seq', description: The frame's last_seq.}
        t_us: {type: integer, minimum: 0, description: 'The instant the frame shows, on the frame header''s clock (capture_us, microseconds).'}
        breathing:
          description: Present while respiration is on.
          type: object
          additionalProperties: false
          required: [phase, signal, hold]
          properties:
            phase: {type: number, minimum: 0, exclusiveMaximum: 1, description: 0 at end-expiration.}
            signal: {type: number, minimum: 0, maximum: 1, description: 'The inspiration share: 0 end-expiration (the CT''s phase), 1 full inspiration.'}
            hold: {type: boolean}
        cardiac:
          description: Present while the heart beats.
          type: object
          additionalProperties: false
          required: [phase, signal, r_waves_us]
          properties:
            phase: {type: number, minimum: 0, exclusiveMaximum: 1, description: 0 at the R wave.}
            signal: {type: number, minimum: 0, maximum: 1, description: 'The contraction: 0 end-diastole (the CT''s phase), 1 end-systole.'}
            r_waves_us:
              description: The R waves since the previous frame (those of the last second at most), on the header's clock.
              type: array
              maxItems: 4
              items: {type: integer, minimum: 0}
    ClosingEvent:
      type: object
      additionalProperties: false
      required: [type, message]
      properties:
        type: {type: string, const: closing}
        message: {type: string, description: 'Why the session ends: deleted, idle, server shutting down.'}

    # ---- Frames ----
    FrameHeader:
      description: The frame's 152-byte header, decoded (the magic checked and dropped; the format by name).
      type: object
      additionalProperties: false
      required: [version, format, frame, capture_us, last_seq, render_us, encode_us, width, height,
                 payload_bytes, flags, projection]
      properties:
        version: {type: integer, const: 1, description: protocol::kVersion.}
        format: {$ref: './openapi.yaml#/components/schemas/PixelFormat'}
        frame: {type: integer, minimum: 1, description: The frame number in the session (gaps are frames replaced unsent).}
        capture_us: {type: integer, minimum: 0, description: 'Server steady clock, us, when the render finished.'}
        last_seq: {$ref: '#/components/schemas/Seq'}
        render_us: {type: integer, minimum: 0, maximum: 4294967295}
        encode_us: {type: integer, minimum: 0, maximum: 4294967295}
        width: {type: integer, minimum: 1, maximum: 8192, description: 'The detector''s cols (cols x rows at most 4096 x 4096).'}
        height: {type: integer, minimum: 1, maximum: 8192, description: The detector's rows.}
        payload_bytes: {type: integer, minimum: 1, maximum: 4294967295}
        flags: {type: integer, enum: [0, 1], description: 'Bit 0: a key frame (h264: an IDR, where a decoder can start).'}
        projection:
          description: 3x4, row-major, LPS mm to pixel (docs/GEOMETRY.md).
          type: array
          items: {type: number}
          minItems: 12
          maxItems: 12
