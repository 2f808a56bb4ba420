openapi: 3.1.0
# The REST side of fluorod (docs/PROTOCOL.md is the guide). This file is the contract that
# tests/conformance/validate.mjs checks every recorded answer against (ctest conformance.*):
# objects the server writes with a fixed set of fields are closed (additionalProperties: false),
# so a renamed, missing or extra field fails. fluorod serves this document as JSON at
# GET /v1/openapi.json. The WebSocket's messages are in docs/asyncapi.yaml, which refers to the
# schemas below (Session, Device, InjectionEcho, the settings).
info:
  title: fluorod
  version: "1"  # protocol::kVersion (protocol/include/fluoro/protocol/messages.h)
  summary: Real-time X-ray (fluoroscopy) render server
  description: |
    REST with JSON bodies, one WebSocket per session for controls and frames
    (docs/asyncapi.yaml), and an MJPEG stream for the simplest clients. Everything is under
    `/v1` except `/healthz` and `/metrics`.

    **Access.** With `--auth-token-file`, every request but `GET /healthz` and the page's static
    files needs a token: `Authorization: Bearer TOKEN`, or `?token=TOKEN` on the WebSocket and
    MJPEG routes. An **operator** token may load, upload, change and delete volumes, read
    `/metrics`, and see every session; a **trainee** token may create sessions and drive and see
    only its own (another trainee's session answers 404). Operator-only operations name the role
    in their security requirement (`bearerAuth: [operator]`) and in `x-fluoro-roles`. Without a
    token file the server is open (the empty security requirement `{}`), and binds to loopback
    only unless `--insecure-open`.

    **Refusals before routing** (any route): a request header over 16 KiB (400), no or an unknown
    token (401, `WWW-Authenticate: Bearer`), a `Host` that is not this server's name (403, field
    `Host`; not on `/healthz`), an `Origin` of another page on a state-changing method or a
    stream upgrade (403, field `Origin`), a body over its route's limit or a declared
    `Content-Length` over `--max-upload-mb` (413, field `body`), a connection cap (503 `busy`,
    then the connection closes), a bug (500 `internal`).

    **Request ids.** Every answer carries `X-Request-Id`: the request's own `X-Request-Id` echoed
    when it is 1 to 128 characters of `[A-Za-z0-9._:-]`, else 16 hex characters the server made.

    **Methods.** A method a path does not have answers 405 `method_not_allowed` (the message
    and the `Allow` header list the allowed ones), the stream routes included. `x-fluoro-other-methods` on each
    path gives those answers. A path under `/v1` that no route has answers 404 `not_found`
    (`x-fluoro-unknown-route`).
  license:
    name: see the repository
    identifier: LicenseRef-Fluoro
servers:
  - url: http://127.0.0.1:8080
    description: a local fluorod (`--port 8080`; `https://` with `--tls-cert`/`--tls-key`)
security:
  - bearerAuth: []
  - {}
tags:
  - name: service
  - name: volumes
  - name: sessions
  - name: records
  - name: render
  - name: streams

x-fluoro-unknown-route:
  description: A path under /v1 (or any non-GET request) that no route has.
  $ref: '#/components/responses/NotFound'

paths:
  /healthz:
    get:
      operationId: getHealth
      tags: [service]
      summary: Health and load (open to probes; no token, no Host check)
      security: []
      responses:
        '200':
          description: The server is up.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Health'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /metrics:
    get:
      operationId: getMetrics
      tags: [service]
      summary: Prometheus text (operator)
      security:
        - bearerAuth: [operator]
        - {}
      x-fluoro-roles: [operator]
      responses:
        '200':
          description: |
            Prometheus text exposition 0.0.4: gauges, `_total` counters and histograms
            (docs/PROTOCOL.md, "Metrics"). The schema asks for each documented series.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            text/plain; version=0.0.4:
              schema: {$ref: '#/components/schemas/MetricsText'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1:
    get:
      operationId: getIndex
      tags: [service]
      summary: The service, its protocol version and its collections
      responses:
        '200':
          description: The index.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Index'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/openapi.json:
    get:
      operationId: getOpenApi
      tags: [service]
      summary: This document, as JSON
      description: docs/openapi.yaml converted to JSON when fluorod is built.
      responses:
        '200':
          description: The OpenAPI document.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/OpenApiDocument'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/files:
    get:
      operationId: listRootFiles
      tags: [volumes]
      summary: What an operator may load from the data root (operators only)
      description: |
        Volume files (`.nii`, `.nii.gz`, `.nrrd`, `.nhdr`, `.mha`, `.mhd`) and folders holding
        `.dcm` files, relative to the data root, sorted; four folders deep at most, 10000
        entries looked at and 500 listed (`truncated`). Symbolic links are neither listed nor
        followed. A path here is what `POST /v1/volumes` takes.
      responses:
        '200':
          description: The files.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/RootFileList'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403':
          description: A trainee, or a server without a data root.
          $ref: '#/components/responses/Forbidden'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/volumes:
    get:
      operationId: listVolumes
      tags: [volumes]
      summary: Every volume, loaded or loading
      responses:
        '200':
          description: The volumes.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [volumes]
                properties:
                  volumes:
                    type: array
                    items: {$ref: '#/components/schemas/Volume'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    post:
      operationId: loadVolume
      tags: [volumes]
      summary: Load a volume from the data root (operator)
      description: |
        A **path** is relative to the data root, or absolute inside it: a DICOM folder (`series`
        picks one of several) or a `.nii`/`.nii.gz`/`.nrrd`/`.nhdr`/`.mha`/`.mhd` file. Answered
        once the volume is on the GPU: 201 new, 200 when that path (and series, and labels) was
        loaded already. `labels` names a label volume on the CT's own grid.
      security:
        - bearerAuth: [operator]
        - {}
      x-fluoro-roles: [operator]
      requestBody:
        required: true
        description: At most 64 KiB.
        content:
          application/json:
            schema: {$ref: '#/components/schemas/LoadVolume'}
            example: {path: chest, name: chest CT}
      responses:
        '200':
          description: That path was loaded already; its volume.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Volume'}
        '201':
          description: Loaded; the new volume (state ready).
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Volume'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403':
          description: |
            A trainee token; a path outside the data root (after `..` and symlinks), a FIFO or
            device, a header's data file outside the root, no data root; a foreign Origin or Host.
          $ref: '#/components/responses/Forbidden'
        '404':
          description: No such file or folder under the data root (field `path` or `labels`).
          $ref: '#/components/responses/NotFound'
        '409':
          description: That path is being loaded already (field `path`).
          $ref: '#/components/responses/Conflict'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422':
          description: Not a readable volume (corrupt, truncated, over `--max-voxels`), or a label volume on another grid (field `labels`).
          $ref: '#/components/responses/Unprocessable'
        '500': {$ref: '#/components/responses/Internal'}
        '503':
          description: 4 volume loads are waiting already; a connection cap.
          $ref: '#/components/responses/Busy'
        '507': {$ref: '#/components/responses/GpuBudget'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/volumes/upload:
    parameters:
      - name: filename
        in: query
        required: true
        description: The file's name; its extension gives the format (`.nii`, `.nii.gz`, `.nrrd`, `.mha`).
        schema: {type: string, minLength: 1}
      - name: name
        in: query
        required: false
        description: The volume's display name (default the filename).
        schema: {type: string}
    post:
      operationId: uploadVolume
      tags: [volumes]
      summary: Upload one volume file (operator)
      description: |
        The body is the file's bytes, streamed to a private file (at most `--max-upload-mb`,
        at most `--max-uploads` at once). A header naming a data file is refused (uploads carry
        their voxels inline).
      security:
        - bearerAuth: [operator]
        - {}
      x-fluoro-roles: [operator]
      requestBody: {$ref: '#/components/requestBodies/VolumeFile'}
      responses: &uploadResponses
        '201':
          description: Uploaded and on the GPU; the new volume (source `upload`).
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Volume'}
        '400':
          description: No `filename`, an unknown extension (field `filename`), an empty body (field `body`).
          $ref: '#/components/responses/BadRequest'
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413':
          description: The upload is over `--max-upload-mb` (the server reads and discards the rest).
          $ref: '#/components/responses/PayloadTooLarge'
        '422':
          description: Not a readable volume; a header naming a data file (field `body`).
          $ref: '#/components/responses/Unprocessable'
        '500': {$ref: '#/components/responses/Internal'}
        '503':
          description: '`--max-uploads` are being received; 4 loads wait; a connection cap.'
          $ref: '#/components/responses/Busy'
        '507': {$ref: '#/components/responses/GpuBudget'}
    put:
      operationId: uploadVolumePut
      tags: [volumes]
      summary: Upload one volume file (operator); as POST
      security:
        - bearerAuth: [operator]
        - {}
      x-fluoro-roles: [operator]
      requestBody: {$ref: '#/components/requestBodies/VolumeFile'}
      responses: *uploadResponses
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/volumes/{id}:
    parameters:
      - $ref: '#/components/parameters/VolumeId'
    get:
      operationId: getVolume
      tags: [volumes]
      summary: One volume
      responses:
        '200':
          description: The volume.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Volume'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such volume (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    delete:
      operationId: deleteVolume
      tags: [volumes]
      summary: Delete a volume (operator)
      security:
        - bearerAuth: [operator]
        - {}
      x-fluoro-roles: [operator]
      responses:
        '204':
          description: Deleted; its GPU memory is freed.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such volume (field `id`).
          $ref: '#/components/responses/NotFound'
        '409':
          description: Sessions use it, or it is still loading (field `id`).
          $ref: '#/components/responses/Conflict'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/volumes/{id}/vessels:
    parameters:
      - $ref: '#/components/parameters/VolumeId'
    get:
      operationId: getVessels
      tags: [volumes]
      summary: Each vessel label's axis (computed when the labels were set)
      responses:
        '200':
          description: The vessel axes.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Vessels'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such volume, or it has no labels (field `id`; the message says how to give it some).
          $ref: '#/components/responses/NotFound'
        '409':
          description: The volume is still loading (field `id`).
          $ref: '#/components/responses/Conflict'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    post:
      operationId: growVessels
      tags: [volumes]
      summary: Grow vessel label 1 from a seed inside an HU window (operator)
      security:
        - bearerAuth: [operator]
        - {}
      x-fluoro-roles: [operator]
      requestBody:
        required: true
        description: At most 64 KiB.
        content:
          application/json:
            schema: {$ref: '#/components/schemas/GrowVessels'}
            example: {seed_mm: [20, 45, 80], hu_min: 250, hu_max: 450}
      responses:
        '201':
          description: The volume, with `labels` [1].
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Volume'}
        '400':
          description: Naming `seed_mm` (outside the volume or the window), `hu_max` (not above `hu_min`), `hu_min` (the region leaks past 4 M voxels), or the body.
          $ref: '#/components/responses/BadRequest'
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such volume (field `id`).
          $ref: '#/components/responses/NotFound'
        '409':
          description: The volume has a vessel map already, sessions use it, or it loads (field `id`).
          $ref: '#/components/responses/Conflict'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/sessions:
    get:
      operationId: listSessions
      tags: [sessions]
      summary: The sessions this token may see (an operator all, a trainee its own)
      responses:
        '200':
          description: The sessions.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [sessions]
                properties:
                  sessions:
                    type: array
                    items: {$ref: '#/components/schemas/Session'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    post:
      operationId: createSession
      tags: [sessions]
      summary: Create a session (operator or trainee; the token that made it owns it)
      parameters:
        - name: continues
          in: query
          required: false
          description: |
            The record id (`record_id`) of this owner's session lost with its node: with a
            database the nodes share (`--database`), the new session continues that record from
            its last checkpoint (same record id, its dose, events, runs and contrast carried
            on). Without one, or when no live record of this owner has that id, a session with
            a record of its own, as without the parameter.
          schema: {type: string, maxLength: 200}
      requestBody: {$ref: '#/components/requestBodies/SessionSpec'}
      responses:
        '201':
          description: The new session; it starts ticking at once.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
            Location:
              description: The session's own path, `/v1/sessions/{id}`.
              required: true
              schema: {type: string, pattern: '^/v1/sessions/([A-Za-z0-9_]{1,32}-)?s[0-9a-f]{32}$'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Session'}
        '400':
          description: Malformed JSON, an unknown field, a wrong type, an out-of-range number, an invalid merged state (SOD >= SID), a frame over the cost limits (field `detector`).
          $ref: '#/components/responses/BadRequest'
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such volume, or it was evicted (field `volume`).
          $ref: '#/components/responses/NotFound'
        '409':
          description: The volume is still loading (field `volume`); the session to continue is live on this node (field `continues`).
          $ref: '#/components/responses/Conflict'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503':
          description: At `--max-sessions` (`too_many_sessions`); a connection cap (`busy`).
          $ref: '#/components/responses/Unavailable'
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/sessions/{id}:
    parameters:
      - $ref: '#/components/parameters/SessionId'
    get:
      operationId: getSession
      tags: [sessions]
      summary: One session (a trainee's own only)
      responses:
        '200':
          description: The session.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Session'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such session, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    patch:
      operationId: updateSession
      tags: [sessions]
      summary: Change a session's settings (any subset of a spec; all or nothing)
      requestBody: {$ref: '#/components/requestBodies/SessionSpec'}
      responses:
        '200':
          description: The session after the change.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Session'}
        '400':
          description: As for POST /v1/sessions; another `volume` than the session's (field `volume`). Nothing changes.
          $ref: '#/components/responses/BadRequest'
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such session, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    delete:
      operationId: deleteSession
      tags: [sessions]
      summary: End a session
      description: Answered once its volume is released (the volume can be deleted next). Its connections get a `closing` event and a close frame.
      responses:
        '204':
          description: Ended.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such session, another trainee's, or a racing DELETE ended it (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/sessions/{id}/ws:
    parameters:
      - $ref: '#/components/parameters/SessionId'
      - $ref: '#/components/parameters/StreamToken'
    get:
      operationId: openSessionSocket
      tags: [streams]
      summary: The session's WebSocket (controls in, events and frames out; docs/asyncapi.yaml)
      description: |
        A WebSocket upgrade. The first event is `state`. Past `--max-session-connections`
        subscribers the upgrade completes, then an `error` event (`busy`) and a close frame follow.
        An upgrade from a page of another origin is refused (403, field `Origin`).
      security:
        - bearerAuth: []
        - tokenQuery: []
        - {}
      parameters:
        - name: Upgrade
          in: header
          required: true
          schema: {type: string, const: websocket}
        - name: Connection
          in: header
          required: true
          schema: {type: string}
        - name: Sec-WebSocket-Key
          in: header
          required: true
          schema: {type: string}
        - name: Sec-WebSocket-Version
          in: header
          required: true
          schema: {type: string, const: '13'}
      responses:
        '101':
          description: Switching protocols; the session's control and frame stream (docs/asyncapi.yaml).
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
            Upgrade:
              required: true
              schema: {type: string}
            Sec-WebSocket-Accept:
              required: true
              schema: {type: string}
        '400':
          description: Not a WebSocket upgrade ("expected a WebSocket upgrade").
          $ref: '#/components/responses/BadRequest'
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such session, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}
      '404': {$ref: '#/components/responses/NotFound'}

  /v1/sessions/{id}/mjpeg:
    parameters:
      - $ref: '#/components/parameters/SessionId'
      - $ref: '#/components/parameters/StreamToken'
    get:
      operationId: streamSessionMjpeg
      tags: [streams]
      summary: The session's frames as MJPEG, for a plain <img>
      description: One JPEG part per frame until the session ends or the client goes (the connection closes after it).
      security:
        - bearerAuth: []
        - tokenQuery: []
        - {}
      responses:
        '200':
          description: The stream.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
            Cache-Control:
              required: true
              schema: {type: string, const: 'no-cache, no-store'}
          content:
            multipart/x-mixed-replace; boundary=fluoroframe:
              schema:
                type: string
                description: '`--fluoroframe`, `Content-Type: image/jpeg`, `Content-Length: N`, a blank line, N bytes of JPEG and CRLF, for each frame.'
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such session, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}
      '404': {$ref: '#/components/responses/NotFound'}

  /v1/sessions/{id}/runs:
    parameters:
      - $ref: '#/components/parameters/SessionId'
    get:
      operationId: listRuns
      tags: [sessions]
      summary: The session's recorded runs (while `record` is on, each pedal-down sequence)
      description: |
        A run is one pedal-down sequence (streaming continuously: one stretch with `record` on),
        and a new one starts when the subtraction mode, the detector matrix or the display look
        changes. At most 16 a session; all sessions' frames share `--max-recording-mib`, the
        session's oldest finished run going first when it is spent (and failing that the run
        stops growing, `truncated`). Runs end with their session.
      responses:
        '200':
          description: The runs, oldest first, and the server's recording budget.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/RunList'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such session, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/sessions/{id}/runs/{run}:
    parameters:
      - $ref: '#/components/parameters/SessionId'
      - name: run
        in: path
        required: true
        description: The run's number (`run` in the list).
        schema: {type: string, minLength: 1}
    get:
      operationId: downloadRun
      tags: [sessions]
      summary: One run as a DICOM X-Ray Angiographic (XA) multi-frame file
      description: |
        Explicit VR little endian. The frames are the native 16-bit display images in the run's
        fixed window; a DSA run carries its masks (Mask Subtraction Sequence, AVG_SUB) for the
        viewer to subtract. docs/PROTOCOL.md, "Recorded runs", lists the attributes.
      responses:
        '200':
          description: The file.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
            Content-Disposition:
              required: true
              schema: {type: string, pattern: '^attachment; filename="fluoro-[^"/]+-run[0-9]+\.dcm"$'}
          content:
            application/dicom:
              schema: {type: string, format: binary}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such session (field `id`), or no run of that number with frames (field `run`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/sessions/{id}/record:
    parameters:
      - $ref: '#/components/parameters/SessionId'
    get:
      operationId: getSessionRecord
      tags: [records]
      summary: The session's record (live), or the record it left when it ended
      description: The same answer as `GET /v1/records/{id}` (the record's id is its session's).
      responses:
        '200':
          description: The record.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/SessionRecord'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such record, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/records:
    get:
      operationId: listRecords
      tags: [records]
      summary: The session records the caller may see (its own; an operator's, all)
      description: |
        The ended sessions' records this node keeps (the newest 1000 the caller may see; with
        --state-dir from its SQLite database, which outlives restarts), oldest first, then the
        live sessions'.
      responses:
        '200':
          description: A line a record.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/RecordList'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/records/{id}:
    parameters:
      - name: id
        in: path
        required: true
        description: A record id (its session's id).
        schema: {type: string, minLength: 1}
    get:
      operationId: getRecord
      tags: [records]
      summary: One session record, live or ended
      responses:
        '200':
          description: The record.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/SessionRecord'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such record, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/records/{id}/rdsr:
    parameters:
      - name: id
        in: path
        required: true
        description: A record id (its session's).
        schema: {type: string, minLength: 1}
    get:
      operationId: getRecordRdsr
      tags: [records]
      summary: The record as a DICOM X-Ray Radiation Dose SR (TID 10001)
      description: |
        docs/PROTOCOL.md, "Dose reports". A live session's report is PARTIAL (a new instance
        each time); an ended session's is COMPLETE, the same instance every time.
      responses:
        '200':
          description: The report, a DICOM Part 10 file.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
            Content-Disposition:
              required: true
              schema: {type: string, pattern: '^attachment; filename="fluoro-[^"/]+-rdsr\.dcm"$'}
          content:
            application/dicom:
              schema: {type: string, format: binary}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such record, or another trainee's (field `id`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/records/{id}/runs/{run}:
    parameters:
      - name: id
        in: path
        required: true
        description: A record id (its session's).
        schema: {type: string, minLength: 1}
      - name: run
        in: path
        required: true
        description: The run's number (`run` in the record's `runs`).
        schema: {type: string, minLength: 1}
    get:
      operationId: getRecordRun
      tags: [records]
      summary: A record's run as DICOM, live or kept on disk after its session ended
      description: |
        docs/PROTOCOL.md, "Runs kept on disk". A live session's run is its
        /v1/sessions/{id}/runs/{run}; an ended session's is the file fluorod --state-dir kept,
        byte for byte what it downloaded as, until --max-recording-mib takes it (the record's
        `stored` then says false). 503 while its session's runs are being written as it ends.
      responses:
        '200':
          description: The run, a DICOM Part 10 file.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
            Content-Disposition:
              required: true
              schema: {type: string, pattern: '^attachment; filename="fluoro-[^"/]+-run[0-9]+\.dcm"$'}
          content:
            application/dicom:
              schema: {type: string, format: binary}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such record, or another trainee's (field `id`); no run of that number kept (field `run`).
          $ref: '#/components/responses/NotFound'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/Busy'}
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

  /v1/render:
    post:
      operationId: renderOnce
      tags: [render]
      summary: One image from a session spec, without a session
      description: |
        The frame a session of the same spec streams first (or its frame `frame`), made by the
        same frame function: the tube's beam, the detector effects, the devices, the motion at
        the frame's time ((frame - 1) / fps) and, with `effects.noise_seed`, the same noise.
        `pedal`, `stream` and `record` say when a session's frames go out and are taken as
        meaning nothing here; `subtraction` other than `off` is refused (a mask is an earlier
        frame of a session). Rendered on the render thread between the sessions' frames; at most
        `--max-renders` queued or running. The body is the pixel format's bytes: `jpeg`
        image/jpeg, `png16` image/png, `raw16` (2 bytes a pixel) and `float32` (4 bytes a pixel,
        the line integrals after the detector chain) application/octet-stream, little-endian,
        row-major.
      parameters:
        - name: frame
          in: query
          required: false
          description: The frame's number in a session of this spec (default 1)
          schema: {type: integer, minimum: 1, maximum: 1000000000}
      requestBody: {$ref: '#/components/requestBodies/SessionSpec'}
      responses:
        '200':
          description: The image.
          headers:
            X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
            X-Fluoro-Width:
              description: Pixels across (the detector's cols).
              required: true
              schema: {type: integer, minimum: 1, maximum: 8192}
            X-Fluoro-Height:
              description: Pixels down (the detector's rows).
              required: true
              schema: {type: integer, minimum: 1, maximum: 8192}
            X-Fluoro-Format:
              required: true
              schema: {$ref: '#/components/schemas/PixelFormat'}
            X-Fluoro-Render-Ms:
              description: Render and read-back time, ms, 3 decimals.
              required: true
              schema: {type: string, pattern: '^[0-9]+\.[0-9]{3}$'}
            X-Fluoro-Projection:
              description: The 3x4 projection matrix, row-major, LPS mm to pixel (docs/GEOMETRY.md), 12 comma-separated numbers (%.17g).
              required: true
              schema:
                type: string
                pattern: '^[-+0-9.eE]+(,[-+0-9.eE]+){11}$'
            X-Fluoro-Frame:
              description: The frame's number (the query's `frame`, 1 by default).
              required: true
              schema: {type: integer, minimum: 1}
            X-Fluoro-Pulse-Dose:
              description: 'One pulse at the spec''s tube: reference air kerma (mGy) and dose-area product (Gy cm^2), comma-separated.'
              required: true
              schema:
                type: string
                pattern: '^[-+0-9.eE]+,[-+0-9.eE]+$'
            X-Fluoro-Tips:
              description: 'With devices: each tip''s pixel, as a session''s `tips` event gives them (a JSON array of {id, px}).'
              required: false
              schema: {type: string, minLength: 2}
          content:
            image/jpeg:
              schema: {type: string, contentMediaType: image/jpeg}
            image/png:
              schema: {type: string, contentMediaType: image/png}
            application/octet-stream:
              schema: {type: string, contentMediaType: application/octet-stream}
        '400':
          description: As for POST /v1/sessions (a frame over the cost limits names `detector`).
          $ref: '#/components/responses/BadRequest'
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: No such volume (field `volume`).
          $ref: '#/components/responses/NotFound'
        '409':
          description: The volume is still loading (field `volume`).
          $ref: '#/components/responses/Conflict'
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '500':
          description: The render or the encode failed (fields `render`, `encode`), or a bug.
          $ref: '#/components/responses/Internal'
        '503':
          description: '`--max-renders` one-shot frames are queued already; a connection cap.'
          $ref: '#/components/responses/Busy'
    x-fluoro-other-methods:
      '405': {$ref: '#/components/responses/MethodNotAllowed'}

components:
  securitySchemes:
    bearerAuth:
      type: http
      scheme: bearer
      description: |
        A token from `--auth-token-file`: an `operator` (every route, every session) or a
        `trainee` (sessions and renders; only its own sessions). Without a token file the server
        is open and needs none.
    tokenQuery:
      type: apiKey
      in: query
      name: token
      description: The same token as `?token=TOKEN`, on the WebSocket and MJPEG routes only (browsers cannot set a WebSocket's headers).

  parameters:
    VolumeId:
      name: id
      in: path
      required: true
      description: A volume id (`phantom`, `v1`, ...).
      schema: {type: string, minLength: 1}
    SessionId:
      name: id
      in: path
      required: true
      description: A session id (`s` and 32 hex digits, after `NODE-` with `--node-id`).
      schema: {type: string, minLength: 1}
    StreamToken:
      name: token
      in: query
      required: false
      description: The bearer token, for clients that cannot set headers (used only when there is no Authorization header).
      schema: {type: string}

  headers:
    X-Request-Id:
      description: The request's `X-Request-Id` when it is 1 to 128 characters of `[A-Za-z0-9._:-]`; else 16 hex characters the server made. In every answer and in the server's log lines for the request.
      required: true
      schema:
        type: string
        pattern: '^[A-Za-z0-9._:-]{1,128}$'
    WWW-Authenticate:
      description: The token scheme.
      required: true
      schema: {type: string, const: Bearer}
    Allow:
      description: The methods the route has (RFC 9110 15.5.6), as the 405's message lists them.
      required: true
      schema:
        type: string
        pattern: '^[A-Z]+(, [A-Z]+)*$'

  requestBodies:
    SessionSpec:
      required: false
      description: A session spec (an empty body is `{}`). At most 1 MiB with `devices`, else 64 KiB.
      content:
        application/json:
          schema: {$ref: '#/components/schemas/SessionSpec'}
          example:
            pose: {primary_deg: 30, secondary_deg: -10}
            detector: {cols: 256, rows: 256}
            fps: 15
            format: jpeg
    VolumeFile:
      required: true
      description: The volume file's bytes (at most `--max-upload-mb`).
      content:
        application/octet-stream:
          schema: {type: string, contentMediaType: application/octet-stream}

  responses:
    BadRequest:
      description: '`bad_request`: malformed JSON, an unknown field, a wrong type, a non-finite or out-of-range number, an invalid merged state; a request header over 16 KiB.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/BadRequestError'}
    Unauthorized:
      description: '`unauthorized`: no token, or one the server does not know (field `Authorization`).'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
        WWW-Authenticate: {$ref: '#/components/headers/WWW-Authenticate'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/UnauthorizedError'}
    Forbidden:
      description: '`forbidden`: a trainee doing an operator''s work; a foreign `Origin` (state-changing requests and upgrades) or `Host`; a path outside the data root.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/ForbiddenError'}
    NotFound:
      description: '`not_found`: no such volume, session, file or route.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/NotFoundError'}
    MethodNotAllowed:
      description: '`method_not_allowed`: the route exists, the method does not ("...: allowed: GET, POST"); `Allow` lists the same methods.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
        Allow: {$ref: '#/components/headers/Allow'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/MethodNotAllowedError'}
    Conflict:
      description: '`conflict`: the volume is in use, still loading, or has its vessels already.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/ConflictError'}
    PayloadTooLarge:
      description: '`payload_too_large`: a body over its route''s limit (64 KiB of JSON, 1 MiB for a session spec, `--max-upload-mb` for an upload, and any declared Content-Length over `--max-upload-mb`), field `body`.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/PayloadTooLargeError'}
    Unprocessable:
      description: '`unprocessable`: a file that is not a readable volume.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/UnprocessableError'}
    GpuBudget:
      description: '`gpu_budget`: the volume does not fit the GPU budget, even after evicting unused volumes.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/GpuBudgetError'}
    Busy:
      description: '`busy`: a bounded queue is full, or a connection cap (the answer comes before the connection closes).'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/BusyError'}
    Unavailable:
      description: '`too_many_sessions` at `--max-sessions`, or `busy`.'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/UnavailableError'}
    Internal:
      description: '`internal`: anything else (a bug: logged; the message says only "internal error").'
      headers:
        X-Request-Id: {$ref: '#/components/headers/X-Request-Id'}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/InternalError'}

  schemas:
    # ---- Errors ----
    ErrorCode:
      description: The refusal's code; each maps to one status (server/src/errors.cpp).
      type: string
      enum: [bad_request, unauthorized, forbidden, not_found, method_not_allowed, conflict,
             payload_too_large, unprocessable, gpu_budget, too_many_sessions, busy, internal]
    Error:
      description: 'Every refusal: `{"error": {"code", "field", "message"}}`.'
      type: object
      additionalProperties: false
      required: [error]
      properties:
        error:
          type: object
          additionalProperties: false
          required: [code, field, message]
          properties:
            code: {$ref: '#/components/schemas/ErrorCode'}
            field:
              description: The offending field as a path (`pose.primary_deg`, `devices[1].points[17]`, `Origin`), or "" for the whole message.
              type: string
            message:
              description: Why, in words (never the client's raw bytes; paths relative to the data root).
              type: string
              minLength: 1
    BadRequestError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: bad_request}}}}}
    UnauthorizedError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: unauthorized}, field: {const: Authorization}}}}}
    ForbiddenError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: forbidden}}}}}
    NotFoundError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: not_found}}}}}
    MethodNotAllowedError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: method_not_allowed}, message: {pattern: 'allowed: '}}}}}
    ConflictError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: conflict}}}}}
    PayloadTooLargeError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: payload_too_large}, field: {const: body}}}}}
    UnprocessableError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: unprocessable}}}}}
    GpuBudgetError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: gpu_budget}}}}}
    BusyError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: busy}}}}}
    UnavailableError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {enum: [busy, too_many_sessions]}}}}}
    InternalError:
      allOf:
        - {$ref: '#/components/schemas/Error'}
        - {type: object, properties: {error: {type: object, properties: {code: {const: internal}}}}}

    # ---- Service ----
    Health:
      type: object
      additionalProperties: false
      required: [status, node, gl_renderer, egl, sessions, max_sessions, volumes, gpu_bytes, uptime_s]
      properties:
        status: {type: string, const: ok}
        node:
          description: '`--node-id`, "" without one.'
          type: string
          pattern: '^[A-Za-z0-9_]{0,32}$'
        gl_renderer: {type: string, description: 'The OpenGL renderer string (llvmpipe, a GPU).'}
        egl: {type: string, description: The EGL platform in use.}
        sessions: {type: integer, minimum: 0}
        max_sessions: {type: integer, minimum: 1}
        volumes: {type: integer, minimum: 0}
        gpu_bytes: {type: integer, minimum: 0}
        uptime_s: {type: number, minimum: 0}
    Index:
      type: object
      additionalProperties: false
      required: [service, protocol_version, volumes, sessions, records, render, openapi]
      properties:
        service: {type: string, const: fluorod}
        protocol_version: {type: integer, const: 1, description: protocol::kVersion}
        volumes: {type: string, const: /v1/volumes}
        sessions: {type: string, const: /v1/sessions}
        records: {type: string, const: /v1/records}
        render: {type: string, const: /v1/render}
        openapi: {type: string, const: /v1/openapi.json}
    OpenApiDocument:
      description: This document (docs/openapi.yaml as JSON).
      type: object
      required: [openapi, info, paths, components]
      properties:
        openapi: {type: string, const: 3.1.0}
        info:
          type: object
          required: [version]
          properties:
            version: {type: string, const: '1'}
    MetricsText:
      description: Prometheus text; each documented series must be there.
      type: string
      allOf:
        - {pattern: '(^|\n)fluoro_sessions [0-9]'}
        - {pattern: '(^|\n)fluoro_connections [0-9]'}
        - {pattern: '(^|\n)fluoro_volumes [0-9]'}
        - {pattern: '(^|\n)fluoro_gpu_bytes [0-9]'}
        - {pattern: '(^|\n)fluoro_gpu_budget_bytes [0-9]'}
        - {pattern: '(^|\n)fluoro_render_queue_depth [0-9]'}
        - {pattern: '(^|\n)fluoro_frames_rendered_total [0-9]'}
        - {pattern: '(^|\n)fluoro_frames_reused_total [0-9]'}
        - {pattern: '(^|\n)fluoro_frames_reduced_total [0-9]'}
        - {pattern: '(^|\n)fluoro_frames_banded_total [0-9]'}
        - {pattern: '(^|\n)fluoro_frames_sent_total [0-9]'}
        - {pattern: '(^|\n)fluoro_frames_dropped_total [0-9]'}
        - {pattern: '(^|\n)fluoro_ticks_skipped_total [0-9]'}
        - {pattern: '(^|\n)fluoro_render_errors_total [0-9]'}
        - {pattern: '(^|\n)fluoro_controls_total [0-9]'}
        - {pattern: '(^|\n)fluoro_control_errors_total [0-9]'}
        - {pattern: '(^|\n)fluoro_http_requests_total [0-9]'}
        - {pattern: '(^|\n)fluoro_http_errors_total [0-9]'}
        - {pattern: '(^|\n)fluoro_volumes_loaded_total [0-9]'}
        - {pattern: '(^|\n)fluoro_volumes_evicted_total [0-9]'}
        - {pattern: '(^|\n)fluoro_sessions_created_total [0-9]'}
        - {pattern: '(^|\n)fluoro_sessions_ended_total [0-9]'}
        - {pattern: '(^|\n)# TYPE fluoro_render_seconds histogram'}
        - {pattern: '(^|\n)fluoro_render_seconds_count [0-9]'}
        - {pattern: '(^|\n)# TYPE fluoro_encode_seconds histogram'}
        - {pattern: '(^|\n)fluoro_encode_seconds_count [0-9]'}

    # ---- Volumes ----
    LoadVolume:
      type: object
      additionalProperties: false
      required: [path]
      properties:
        path:
          description: Relative to the data root, or absolute inside it.
          type: string
          minLength: 1
        series: {type: string, description: 'Which DICOM series of a folder of several.'}
        name: {type: string, description: 'The display name (default the file or folder name).'}
        labels: {type: string, description: 'A label volume file under the data root, on the CT''s grid.'}
    GrowVessels:
      type: object
      additionalProperties: false
      required: [seed_mm, hu_min, hu_max]
      properties:
        seed_mm:
          description: LPS mm, inside the volume and the window.
          type: array
          items: {type: number, minimum: -5000, maximum: 5000}
          minItems: 3
          maxItems: 3
        hu_min: {type: number, minimum: -1024, maximum: 32767}
        hu_max: {type: number, minimum: -1024, maximum: 32767, description: Above hu_min.}
    Volume:
      description: A volume. `dims`, `spacing_mm`, `origin_mm`, `hu_range` and `runs_identity` appear once its file is read (a loading volume may lack them).
      type: object
      additionalProperties: false
      required: [id, name, source, state, sessions, gpu_bytes, labels]
      properties:
        id:
          type: string
          pattern: '^(phantom|v[0-9]+)$'
        name: {type: string}
        source:
          description: '`built-in`, `upload`, or the path under the data root (`#series`, ` + labels FILE`).'
          type: string
          minLength: 1
        state: {type: string, enum: [ready, loading]}
        sessions: {type: integer, minimum: 0, description: Sessions using it.}
        gpu_bytes: {type: integer, minimum: 0}
        labels:
          description: The vessel labels an injection may name (the phantom has 1-10).
          type: array
          uniqueItems: true
          items: {type: integer, minimum: 1, maximum: 255}
        dims:
          type: array
          items: {type: integer, minimum: 1}
          minItems: 3
          maxItems: 3
        spacing_mm:
          type: array
          items: {type: number, exclusiveMinimum: 0}
          minItems: 3
          maxItems: 3
        origin_mm:
          type: array
          items: {type: number}
          minItems: 3
          maxItems: 3
        hu_range:
          type: array
          items: {type: integer, minimum: -32768, maximum: 32767}
          minItems: 2
          maxItems: 2
        runs_identity:
          type: string
          enum: [anonymous, patient]
          description: Whose name its recorded runs carry. `patient` only under `fluorod --runs-identity patient`, for a DICOM CT whose patient tags pass the checks.
        runs_identity_refused:
          type: string
          description: Why the CT's patient tags were not used (the tag and the rule, never its value); present only when the operator allowed them.
    Vessels:
      type: object
      additionalProperties: false
      required: [vessels]
      properties:
        vessels:
          type: array
          items: {$ref: '#/components/schemas/VesselAxis'}
    VesselAxis:
      description: One vessel label summarised as a straight line (the principal axis of its voxel centres).
      type: object
      additionalProperties: false
      required: [label, name, blood_flow_ml_s, voxels, radius_mm, centreline]
      properties:
        label: {type: integer, minimum: 1, maximum: 255}
        name:
          description: The vessel's name where known (the phantom's), else null.
          type: [string, 'null']
        blood_flow_ml_s:
          description: The vessel's resting blood flow (docs/PHYSICS.md), null where not known.
          type: [number, 'null']
          exclusiveMinimum: 0
        voxels: {type: integer, minimum: 1}
        radius_mm: {type: number, exclusiveMinimum: 0}
        centreline:
          description: The two ends, LPS mm, in the direction of the axis's largest component.
          type: array
          minItems: 2
          maxItems: 2
          items: {$ref: '#/components/schemas/Point3'}

    # ---- Shared pieces ----
    Point3:
      type: array
      items: {type: number}
      minItems: 3
      maxItems: 3
    PixelFormat:
      type: string
      enum: [jpeg, png16, raw16, float32, h264]
    Method:
      type: string
      enum: [seed, slices, raymarch, siddon, slices-cpu]
    StreamMode:
      type: string
      enum: [continuous, pedal]
    SubtractionMode:
      type: string
      enum: ['off', dsa, roadmap]
    Material:
      type: string
      enum: [nitinol, stainless_steel, pt_w, pt_ir, platinum, cocr, pebax, pebax_baso4_20,
             pebax_baso4_30, pebax_baso4_40, pebax_w_20, tantalum]
    DeviceId:
      type: string
      pattern: '^[A-Za-z0-9_.-]{1,32}$'
    DevicePoints:
      description: LPS mm, proximal to distal (the last point is the tip); 2 to 4096 points within +-5000 mm. The server also refuses segments under 0.001 mm, turns over 90 degrees and bends sharper than the tube.
      type: array
      minItems: 2
      maxItems: 4096
      items:
        type: array
        items: {type: number, minimum: -5000, maximum: 5000}
        minItems: 3
        maxItems: 3

    # ---- Settings (a session spec's parts; the WebSocket's controls of the same names) ----
    PoseSetting:
      description: The C-arm. Each optional; absent fields keep their value. SOD < SID (checked on the merged pose too).
      type: object
      additionalProperties: false
      properties:
        primary_deg: {type: number, minimum: -180, maximum: 180, description: 'LAO (+) / RAO (-).'}
        secondary_deg: {type: number, minimum: -90, maximum: 90, description: 'Cranial (+) / caudal (-).'}
        sid_mm: {type: number, exclusiveMinimum: 0, maximum: 5000, description: Source to image.}
        sod_mm: {type: number, exclusiveMinimum: 0, maximum: 5000, description: Source to object (isocentre); below sid_mm.}
        table_mm:
          description: The table's offset, LPS mm, each within +-2000.
          type: array
          items: {type: number, minimum: -2000, maximum: 2000}
          minItems: 3
          maxItems: 3
    DetectorSetting:
      description: Each optional. A session's frame has at most 4096 x 4096 pixels in all (cols x rows; either may reach 8192), within the cost limits.
      type: object
      additionalProperties: false
      properties:
        width_mm: {type: number, exclusiveMinimum: 0, maximum: 2000}
        height_mm: {type: number, exclusiveMinimum: 0, maximum: 2000}
        cols: {type: integer, minimum: 1, maximum: 8192}
        rows: {type: integer, minimum: 1, maximum: 8192}
    BeamSetting:
      description: The X-ray tube. Each optional. A spectrum the filtration leaves empty is refused (field `beam`); `polychromatic` needs method raymarch.
      type: object
      additionalProperties: false
      properties:
        kvp: {type: number, minimum: 40, maximum: 150}
        ma: {type: number, exclusiveMinimum: 0, maximum: 1000}
        pulse_ms: {type: number, exclusiveMinimum: 0, maximum: 100}
        al_mm: {type: number, minimum: 0, maximum: 20}
        cu_mm: {type: number, minimum: 0, maximum: 2}
        polychromatic: {type: boolean}
        abc: {type: boolean, description: 'Automatic brightness control (moves kvp, ma, pulse_ms, cu_mm).'}
    EffectsSetting:
      description: The detector-side effects. Each optional.
      type: object
      additionalProperties: false
      properties:
        noise: {type: boolean}
        blur_px: {type: number, minimum: 0, maximum: 10}
        scatter_spr: {type: number, minimum: 0, maximum: 10, description: A fixed scatter-to-primary ratio instead of the model's; 0 none.}
        scatter: {type: boolean, description: The scatter model.}
        grid: {type: boolean, description: 'The anti-scatter grid (default true).'}
        collimation:
          description: Left, right, top, bottom shares of the detector.
          type: array
          items: {type: number, minimum: 0, maximum: 0.45}
          minItems: 4
          maxItems: 4
        temporal_filter: {type: number, minimum: 0, maximum: 0.95, description: "Recursive temporal filtering's weight w: frame n shows w times the last shown plus (1 - w) times its own, in the log domain (a session's frames only: a one-shot render refuses it). 0: off."}
        noise_seed:
          description: 'Frame n''s noise drawn from this seed and n: the same in a session, a one-shot render and `fluoro render --spec`. Absent: from n alone.'
          type: integer
          minimum: 0
          maximum: 9007199254740991

    MotionSetting:
      description: 'Patient motion (docs/PHYSICS.md, "Patient motion"), each kind off by default; absent fields keep their value. A volume that does not come with its anatomy (the phantom does) needs dome_mm and spine_mm, or centre_mm and radius_mm, before the kind can be on.'
      type: object
      additionalProperties: false
      properties:
        respiration:
          type: object
          additionalProperties: false
          properties:
            'on': {type: boolean}
            period_s: {type: number, minimum: 1, maximum: 30, description: 'One breath (default 4).'}
            amplitude_mm: {type: number, minimum: 0, maximum: 30, description: 'The diaphragm dome''s inferior excursion at full inspiration (default 12).'}
            shape: {type: integer, minimum: 1, maximum: 4, description: 'n of the trace sin^2n (Lujan et al. 1999; default 2): larger rests longer at end-expiration.'}
            hold: {type: boolean, description: Breath-hold - the trace stops where it is.}
            dome_mm: {type: number, minimum: -5000, maximum: 5000, description: 'S (z) of the diaphragm dome, LPS mm.'}
            spine_mm: {type: number, minimum: -5000, maximum: 5000, description: 'P (y) of the vertebral bodies'' anterior face, LPS mm: nothing behind it within 40 mm of midline_mm moves.'}
            midline_mm: {type: number, minimum: -5000, maximum: 5000, description: 'L (x) of the spine''s axis, LPS mm (absent: 0, the isocentre a centred patient''s spine lies on): the still column is 40 mm either side of it, all moving 70 mm out (the posterior lung bases).'}
        cardiac:
          type: object
          additionalProperties: false
          properties:
            'on': {type: boolean}
            rate_bpm: {type: number, minimum: 30, maximum: 200, description: 'Default 70.'}
            amplitude_mm: {type: number, minimum: 0, maximum: 15, description: 'The heart surface''s inward excursion at end-systole (default 8).'}
            centre_mm:
              description: The heart's centre, LPS mm.
              type: array
              items: {type: number, minimum: -5000, maximum: 5000}
              minItems: 3
              maxItems: 3
            radius_mm: {type: number, exclusiveMinimum: 0, maximum: 150, description: A sphere of the heart's volume.}
    MotionState:
      description: The motion settings as they are now; the anatomy null where the volume gives none and no client has.
      type: object
      additionalProperties: false
      required: [respiration, cardiac]
      properties:
        respiration:
          type: object
          additionalProperties: false
          required: ['on', period_s, amplitude_mm, shape, hold, dome_mm, spine_mm, midline_mm]
          properties:
            'on': {type: boolean}
            period_s: {$ref: '#/components/schemas/MotionSetting/properties/respiration/properties/period_s'}
            amplitude_mm: {$ref: '#/components/schemas/MotionSetting/properties/respiration/properties/amplitude_mm'}
            shape: {$ref: '#/components/schemas/MotionSetting/properties/respiration/properties/shape'}
            hold: {type: boolean}
            dome_mm: {type: [number, 'null']}
            spine_mm: {type: [number, 'null']}
            midline_mm: {type: [number, 'null'], description: 'null: 0 is used.'}
        cardiac:
          type: object
          additionalProperties: false
          required: ['on', rate_bpm, amplitude_mm, centre_mm, radius_mm]
          properties:
            'on': {type: boolean}
            rate_bpm: {$ref: '#/components/schemas/MotionSetting/properties/cardiac/properties/rate_bpm'}
            amplitude_mm: {$ref: '#/components/schemas/MotionSetting/properties/cardiac/properties/amplitude_mm'}
            centre_mm:
              oneOf:
                - {type: 'null'}
                - {type: array, items: {type: number}, minItems: 3, maxItems: 3}
            radius_mm: {type: [number, 'null']}

    # ---- Devices ----
    DeviceSpec:
      description: 'A device as a client sends it (docs/PROTOCOL.md, "Devices"): each kind takes only its own fields.'
      type: object
      required: [id, kind, points]
      properties:
        kind: {type: string, enum: [guidewire, catheter, coil, stent]}
      allOf:
        - if: {type: object, required: [kind], properties: {kind: {const: guidewire}}}
          then: {$ref: '#/components/schemas/GuidewireSpec'}
        - if: {type: object, required: [kind], properties: {kind: {const: catheter}}}
          then: {$ref: '#/components/schemas/CatheterSpec'}
        - if: {type: object, required: [kind], properties: {kind: {const: coil}}}
          then: {$ref: '#/components/schemas/CoilSpec'}
        - if: {type: object, required: [kind], properties: {kind: {const: stent}}}
          then: {$ref: '#/components/schemas/StentSpec'}
    GuidewireSpec:
      type: object
      additionalProperties: false
      required: [id, kind, points, diameter_mm]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: guidewire}
        points: {$ref: '#/components/schemas/DevicePoints'}
        diameter_mm: {type: number, minimum: 0.1, maximum: 1.5, description: '0.014" 0.36, 0.018" 0.46, 0.035" 0.89.'}
        material: {$ref: '#/components/schemas/Material', description: Default nitinol.}
        tip:
          description: The radiopaque distal coil, the last length_mm of the wire.
          type: object
          additionalProperties: false
          required: [length_mm]
          properties:
            length_mm: {type: number, exclusiveMinimum: 0, maximum: 100}
            material: {$ref: '#/components/schemas/Material', description: Default pt_w.}
    CatheterSpec:
      type: object
      additionalProperties: false
      required: [id, kind, points, outer_mm, inner_mm]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: catheter}
        points: {$ref: '#/components/schemas/DevicePoints'}
        outer_mm: {type: number, minimum: 0.6, maximum: 4.0, description: '4-8 F: 1.33-2.67 mm.'}
        inner_mm: {type: number, minimum: 0.2, maximum: 4.0, description: Below outer_mm.}
        material: {$ref: '#/components/schemas/Material', description: Default pebax_baso4_30.}
        markers:
          type: array
          maxItems: 16
          items: {$ref: '#/components/schemas/Marker'}
    Marker:
      description: A marker band, 0.05 mm thick on the outer surface.
      type: object
      additionalProperties: false
      required: [at_mm, length_mm]
      properties:
        at_mm: {type: number, minimum: 0, maximum: 10000, description: Arc length from the tip to the band's distal edge.}
        length_mm: {type: number, exclusiveMinimum: 0, maximum: 5}
        material: {$ref: '#/components/schemas/Material', description: Default pt_ir.}
    CoilSpec:
      type: object
      additionalProperties: false
      required: [id, kind, points, wire_mm, loop_mm, pitch_mm]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: coil}
        points: {$ref: '#/components/schemas/DevicePoints'}
        wire_mm: {type: number, minimum: 0.05, maximum: 0.5}
        loop_mm: {type: number, minimum: 0.5, maximum: 30, description: At least twice wire_mm.}
        pitch_mm: {type: number, exclusiveMinimum: 0, maximum: 10, description: At least wire_mm.}
        material: {$ref: '#/components/schemas/Material', description: Default platinum.}
    StentSpec:
      type: object
      additionalProperties: false
      required: [id, kind, points, diameter_mm, wire_mm, pitch_mm, wires]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: stent}
        points: {$ref: '#/components/schemas/DevicePoints'}
        diameter_mm: {type: number, minimum: 2, maximum: 40}
        wire_mm: {type: number, minimum: 0.05, maximum: 0.3}
        pitch_mm: {type: number, exclusiveMinimum: 0, maximum: 50, description: At least wire_mm.}
        wires: {type: integer, minimum: 1, maximum: 24, description: Wires of each hand.}
        material: {$ref: '#/components/schemas/Material', description: Default nitinol.}
    DeviceSet:
      description: The whole set, replacing the last; at most 16 devices, ids unique.
      type: array
      maxItems: 16
      items: {$ref: '#/components/schemas/DeviceSpec'}

    Device:
      description: 'A device as the server gives it back (`devices` of a session): the kind''s default material filled in, a catheter an injection went through with `lumen_contrast_mg_ml`.'
      type: object
      required: [id, kind, points, material]
      properties:
        kind: {type: string, enum: [guidewire, catheter, coil, stent]}
      allOf:
        - if: {type: object, required: [kind], properties: {kind: {const: guidewire}}}
          then: {$ref: '#/components/schemas/Guidewire'}
        - if: {type: object, required: [kind], properties: {kind: {const: catheter}}}
          then: {$ref: '#/components/schemas/Catheter'}
        - if: {type: object, required: [kind], properties: {kind: {const: coil}}}
          then: {$ref: '#/components/schemas/Coil'}
        - if: {type: object, required: [kind], properties: {kind: {const: stent}}}
          then: {$ref: '#/components/schemas/Stent'}
    Guidewire:
      type: object
      additionalProperties: false
      required: [id, kind, points, material, diameter_mm]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: guidewire}
        points: {$ref: '#/components/schemas/DevicePoints'}
        material: {$ref: '#/components/schemas/Material'}
        diameter_mm: {$ref: '#/components/schemas/GuidewireSpec/properties/diameter_mm'}
        tip:
          type: object
          additionalProperties: false
          required: [length_mm, material]
          properties:
            length_mm: {type: number, exclusiveMinimum: 0, maximum: 100}
            material: {$ref: '#/components/schemas/Material'}
    Catheter:
      type: object
      additionalProperties: false
      required: [id, kind, points, material, outer_mm, inner_mm]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: catheter}
        points: {$ref: '#/components/schemas/DevicePoints'}
        material: {$ref: '#/components/schemas/Material'}
        outer_mm: {$ref: '#/components/schemas/CatheterSpec/properties/outer_mm'}
        inner_mm: {$ref: '#/components/schemas/CatheterSpec/properties/inner_mm'}
        markers:
          description: Present when the catheter has bands.
          type: array
          minItems: 1
          maxItems: 16
          items:
            type: object
            additionalProperties: false
            required: [at_mm, length_mm, material]
            properties:
              at_mm: {type: number, minimum: 0, maximum: 10000}
              length_mm: {type: number, exclusiveMinimum: 0, maximum: 5}
              material: {$ref: '#/components/schemas/Material'}
        lumen_contrast_mg_ml:
          description: The iodine filling the lumen after an injection through it.
          type: number
          exclusiveMinimum: 0
          maximum: 400
    Coil:
      type: object
      additionalProperties: false
      required: [id, kind, points, material, wire_mm, loop_mm, pitch_mm]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: coil}
        points: {$ref: '#/components/schemas/DevicePoints'}
        material: {$ref: '#/components/schemas/Material'}
        wire_mm: {$ref: '#/components/schemas/CoilSpec/properties/wire_mm'}
        loop_mm: {$ref: '#/components/schemas/CoilSpec/properties/loop_mm'}
        pitch_mm: {$ref: '#/components/schemas/CoilSpec/properties/pitch_mm'}
    Stent:
      type: object
      additionalProperties: false
      required: [id, kind, points, material, diameter_mm, wire_mm, pitch_mm, wires]
      properties:
        id: {$ref: '#/components/schemas/DeviceId'}
        kind: {type: string, const: stent}
        points: {$ref: '#/components/schemas/DevicePoints'}
        material: {$ref: '#/components/schemas/Material'}
        diameter_mm: {$ref: '#/components/schemas/StentSpec/properties/diameter_mm'}
        wire_mm: {$ref: '#/components/schemas/StentSpec/properties/wire_mm'}
        pitch_mm: {$ref: '#/components/schemas/StentSpec/properties/pitch_mm'}
        wires: {$ref: '#/components/schemas/StentSpec/properties/wires'}

    # ---- Sessions ----
    SessionSpec:
      description: A session's settings, all optional (defaults on create, unchanged on PATCH). Validated whole; unknown fields are refused.
      type: object
      additionalProperties: false
      properties:
        volume: {type: string, minLength: 1, description: 'A volume id (default phantom). Fixed for a session.'}
        pose: {$ref: '#/components/schemas/PoseSetting'}
        detector: {$ref: '#/components/schemas/DetectorSetting'}
        method: {$ref: '#/components/schemas/Method'}
        fps: {type: number, minimum: 1, maximum: 60}
        format: {$ref: '#/components/schemas/PixelFormat'}
        stream: {$ref: '#/components/schemas/StreamMode'}
        pedal: {type: boolean}
        record: {type: boolean, description: 'Keep runs (GET /v1/sessions/{id}/runs); default false.'}
        jpeg_quality: {type: integer, minimum: 1, maximum: 100}
        video_kbps: {type: integer, minimum: 0, maximum: 100000, description: "h264's ceiling in kbit/s (one frame of VBV); 0: by the frame's area."}
        radiograph: {type: boolean, description: 'Display look: false = fluoroscopy (dense is dark).'}
        adaptive: {type: boolean, description: Cheaper quality levels while the C-arm moves.}
        beam: {$ref: '#/components/schemas/BeamSetting'}
        effects: {$ref: '#/components/schemas/EffectsSetting'}
        subtraction: {$ref: '#/components/schemas/SubtractionMode'}
        devices: {$ref: '#/components/schemas/DeviceSet'}
        motion: {$ref: '#/components/schemas/MotionSetting'}

    Session:
      description: A session's settings as they are now, its counters, dose and devices.
      type: object
      additionalProperties: false
      required: [id, volume, pose, detector, method, fps, format, stream, pedal, record, jpeg_quality, video_kbps,
                 radiograph, adaptive, last_seq, connections, frames_rendered, frames_still,
                 frames_delivered, frames_dropped, ticks_skipped, fluoro_time_s, air_kerma_mgy,
                 dap_gy_cm2, pulses, dose_model, beam, effects, subtraction, motion, devices,
                 active_boluses, injections, last_error, ws, mjpeg, runs]
      properties:
        id:
          type: string
          pattern: '^([A-Za-z0-9_]{1,32}-)?s[0-9a-f]{32}$'
        record_id:
          type: string
          pattern: '^([A-Za-z0-9_]{1,32}-)?s[0-9a-f]{32}$'
          description: Its record's id (GET /v1/records/{id}); a session recreated after its node was lost continues it (`POST /v1/sessions?continues=`).
        volume: {type: string, minLength: 1}
        pose:
          type: object
          additionalProperties: false
          required: [primary_deg, secondary_deg, sid_mm, sod_mm, table_mm]
          properties:
            primary_deg: {$ref: '#/components/schemas/PoseSetting/properties/primary_deg'}
            secondary_deg: {$ref: '#/components/schemas/PoseSetting/properties/secondary_deg'}
            sid_mm: {$ref: '#/components/schemas/PoseSetting/properties/sid_mm'}
            sod_mm: {$ref: '#/components/schemas/PoseSetting/properties/sod_mm'}
            table_mm: {$ref: '#/components/schemas/PoseSetting/properties/table_mm'}
        detector:
          type: object
          additionalProperties: false
          required: [width_mm, height_mm, cols, rows]
          properties:
            width_mm: {$ref: '#/components/schemas/DetectorSetting/properties/width_mm'}
            height_mm: {$ref: '#/components/schemas/DetectorSetting/properties/height_mm'}
            cols: {$ref: '#/components/schemas/DetectorSetting/properties/cols'}
            rows: {$ref: '#/components/schemas/DetectorSetting/properties/rows'}
        method: {$ref: '#/components/schemas/Method'}
        fps: {type: number, minimum: 1, maximum: 60}
        format: {$ref: '#/components/schemas/PixelFormat'}
        stream: {$ref: '#/components/schemas/StreamMode'}
        pedal: {type: boolean}
        record: {type: boolean}
        jpeg_quality: {type: integer, minimum: 1, maximum: 100}
        video_kbps: {type: integer, minimum: 0, maximum: 100000}
        radiograph: {type: boolean}
        adaptive: {type: boolean}
        last_seq: {type: integer, minimum: 0, description: The last control message applied.}
        connections: {type: integer, minimum: 0, description: WebSocket and MJPEG subscribers.}
        frames_rendered: {type: integer, minimum: 0}
        frames_still: {type: integer, minimum: 0, description: Frames at rest (full quality).}
        frames_delivered: {type: integer, minimum: 0}
        frames_dropped: {type: integer, minimum: 0}
        ticks_skipped: {type: integer, minimum: 0}
        fluoro_time_s: {type: number, minimum: 0, description: 'Fluoroscopy (beam-on) time: a pulse period for each pulse (one a tick while frames are due and someone watches: always in continuous mode, with the pedal down in pedal mode).'}
        air_kerma_mgy: {type: number, minimum: 0, description: Cumulative reference air kerma.}
        dap_gy_cm2: {type: number, minimum: 0, description: Cumulative dose-area product.}
        pulses: {type: integer, minimum: 0, description: One per tick on which a frame is due.}
        dose_model: {type: string, minLength: 1}
        beam:
          description: The tube as it is now (the ABC moves kvp, ma, pulse_ms and cu_mm).
          type: object
          additionalProperties: false
          required: [kvp, ma, pulse_ms, al_mm, cu_mm, polychromatic, abc, abc_signal_ratio,
                     abc_dose_capped, dose_rate_mgy_min, dose_rate_cap_mgy_min]
          properties:
            kvp: {$ref: '#/components/schemas/BeamSetting/properties/kvp'}
            ma: {$ref: '#/components/schemas/BeamSetting/properties/ma'}
            pulse_ms: {$ref: '#/components/schemas/BeamSetting/properties/pulse_ms'}
            al_mm: {$ref: '#/components/schemas/BeamSetting/properties/al_mm'}
            cu_mm: {$ref: '#/components/schemas/BeamSetting/properties/cu_mm'}
            polychromatic: {type: boolean}
            abc: {type: boolean}
            abc_signal_ratio: {type: number, minimum: 0, description: The last frame's measured over target signal (0 while the ABC is off).}
            abc_dose_capped: {type: boolean, description: The ABC wanted more current than the dose-rate cap allows.}
            dose_rate_mgy_min: {type: number, minimum: 0, description: 'Air kerma rate 30 cm from the detector toward the source (21 CFR 1020.32).'}
            dose_rate_cap_mgy_min: {type: number, exclusiveMinimum: 0, description: The cap (88).}
        effects:
          type: object
          additionalProperties: false
          required: [noise, blur_px, scatter_spr, scatter, grid, scatter_model, collimation, temporal_filter, noise_seed]
          properties:
            noise: {type: boolean}
            blur_px: {$ref: '#/components/schemas/EffectsSetting/properties/blur_px'}
            scatter_spr: {$ref: '#/components/schemas/EffectsSetting/properties/scatter_spr'}
            scatter: {type: boolean}
            grid: {type: boolean}
            scatter_model:
              description: The scatter model's last estimate (zeros while it is off).
              type: object
              additionalProperties: false
              required: [water_equivalent_mm, air_gap_mm, spr_no_grid, spr]
              properties:
                water_equivalent_mm: {type: number, minimum: 0}
                air_gap_mm: {type: number, minimum: 0}
                spr_no_grid: {type: number, minimum: 0}
                spr: {type: number, minimum: 0}
            collimation: {$ref: '#/components/schemas/EffectsSetting/properties/collimation'}
            temporal_filter: {$ref: '#/components/schemas/EffectsSetting/properties/temporal_filter'}
            noise_seed:
              description: The seed, or null when none was given.
              type: [integer, 'null']
              minimum: 0
              maximum: 9007199254740991
        subtraction: {$ref: '#/components/schemas/SubtractionMode'}
        motion: {$ref: '#/components/schemas/MotionState'}
        devices:
          type: array
          maxItems: 16
          items: {$ref: '#/components/schemas/Device'}
        active_boluses: {type: integer, minimum: 0, maximum: 8}
        injections:
          description: The last 64 accepted injections, as their `injection` events.
          type: array
          maxItems: 64
          items: {$ref: '#/components/schemas/InjectionEcho'}
        last_error: {type: string, description: The last render failure ("" when none).}
        ws:
          type: string
          pattern: '^/v1/sessions/[^/]+/ws$'
        mjpeg:
          type: string
          pattern: '^/v1/sessions/[^/]+/mjpeg$'
        runs:
          type: string
          pattern: '^/v1/sessions/[^/]+/runs$'

    RootFileList:
      type: object
      additionalProperties: false
      required: [files, truncated]
      properties:
        files:
          type: array
          maxItems: 500
          items:
            type: object
            additionalProperties: false
            required: [path, kind, bytes, files]
            properties:
              path: {type: string, minLength: 1, description: Relative to the data root.}
              kind: {type: string, enum: [volume, dicom], description: 'A volume file, or a folder of DICOM files (a series, or several: `series` picks one).'}
              bytes: {type: integer, minimum: 0}
              files: {type: integer, minimum: 1, description: A DICOM folder's .dcm files (1 for a volume file).}
        truncated: {type: boolean, description: A limit was reached; the list is not complete.}

    RunList:
      type: object
      additionalProperties: false
      required: [runs, recording_budget_bytes, recording_used_bytes]
      properties:
        runs:
          type: array
          description: 'The runs held: in memory or spooled (16 at most), and with --state-dir those kept as files while the session went on.'
          maxItems: 1024
          items: {$ref: '#/components/schemas/Run'}
        recording_budget_bytes: {type: integer, minimum: 0, description: '--max-recording-mib, in bytes: all sessions together (the disk''s with --state-dir).'}
        recording_used_bytes: {type: integer, minimum: 0, description: 'What the runs hold of it: their frames, and with --state-dir the files kept for ended sessions.'}

    Run:
      description: A recorded run.
      type: object
      additionalProperties: false
      required: [run, started, frames, duration_s, subtraction, masks, cols, rows, air_kerma_mgy,
                 dap_gy_cm2, bytes, recording, truncated, dicom]
      properties:
        run: {type: integer, minimum: 1, description: 'Its number in the session, from 1.'}
        started: {type: string, format: date-time, description: The first frame's capture time (UTC).}
        frames: {type: integer, minimum: 0}
        duration_s: {type: number, minimum: 0, description: From the first frame to the last.}
        subtraction: {$ref: '#/components/schemas/SubtractionMode'}
        masks: {type: integer, minimum: 0, description: 'DSA masks taken during the run (each run takes its own at its start).'}
        cols: {type: integer, minimum: 1}
        rows: {type: integer, minimum: 1}
        air_kerma_mgy: {type: number, minimum: 0, description: Reference air kerma of the run's pulses.}
        dap_gy_cm2: {type: number, minimum: 0, description: Its kerma-area product.}
        bytes: {type: integer, minimum: 0, description: 'What its frames hold of the budget (2 bytes a pixel; memory, or the disk with --state-dir).'}
        recording: {type: boolean, description: The session records into it now.}
        truncated: {type: boolean, description: The recording budget was spent; later frames were not kept.}
        dicom:
          type: string
          pattern: '^/v1/sessions/[^/]+/runs/[0-9]+$'
        series_uid: {type: string, pattern: '^[0-9.]{1,64}$', description: 'Its DICOM file''s Series Instance UID (a PACS finds it by it).'}
        sop_uid: {type: string, pattern: '^[0-9.]{1,64}$', description: Its SOP Instance UID.}

    RecordList:
      type: object
      additionalProperties: false
      required: [records]
      properties:
        records:
          type: array
          items: {$ref: '#/components/schemas/RecordLine'}

    RecordLine:
      description: A record's line in `GET /v1/records`.
      type: object
      additionalProperties: false
      required: [id, owner, volume, started, ended, live, fluoro_time_s, pulses, air_kerma_mgy,
                 dap_gy_cm2, contrast_ml, runs, href]
      properties:
        id: {type: string, minLength: 1}
        owner: {type: string, description: 'The token name that created the session ("" when the server is open).'}
        volume: {type: string}
        started: {type: string, format: date-time}
        ended: {type: [string, 'null'], format: date-time}
        live: {type: boolean}
        checkpointed:
          type: string
          format: date-time
          description: A live session's checkpoint in the database (its node rewrites it at least every 5 s).
        lost:
          type: boolean
          description: |
            A live session's checkpoint not written for 20 s: its node is gone. Read with `live`
            false and `ended` null; a client may still continue it (`?continues=`).
        fluoro_time_s: {type: number, minimum: 0}
        pulses: {type: integer, minimum: 0}
        air_kerma_mgy: {type: number, minimum: 0}
        dap_gy_cm2: {type: number, minimum: 0}
        contrast_ml: {type: number, minimum: 0}
        runs: {type: integer, minimum: 0}
        href: {type: string, pattern: '^/v1/records/[^/]+$'}

    RecordDose:
      description: Beam-on time and dose over some pulses (a pulse period each); the objects that
        include it close themselves (unevaluatedProperties).
      type: object
      required: [time_s, pulses, air_kerma_mgy, dap_gy_cm2]
      properties:
        time_s: {type: number, minimum: 0}
        pulses: {type: integer, minimum: 0}
        air_kerma_mgy: {type: number, minimum: 0, description: 'Reference air kerma (Ka,r) at the IRP.'}
        dap_gy_cm2: {type: number, minimum: 0, description: Kerma-area product.}

    SessionRecord:
      description: |
        What a real lab keeps of a procedure (docs/PROTOCOL.md, "Session records"): when it ran,
        its irradiation events, its runs, its contrast and its devices. The totals are the
        session's own (`fluoro_time_s`, `pulses`, `air_kerma_mgy`, `dap_gy_cm2`), and they are the
        sums of the events' (but `events_omitted`'s).
      type: object
      additionalProperties: false
      required: [id, session, owner, node, volume, started, ended, end_reason, live, duration_s,
                 fluoro_time_s, pulses, air_kerma_mgy, dap_gy_cm2, fluoroscopy, acquisition,
                 contrast, devices, devices_omitted, events, events_omitted, runs, dicom]
      properties:
        id:
          type: string
          minLength: 1
          description: The record's id (its session's, or that of the session it continues).
        session: {type: string, minLength: 1}
        owner: {type: string}
        node: {type: string, description: '--node-id of the node that ran it (its last part).'}
        continued_from:
          type: string
          description: |
            The node that ran the session before its client recreated it here (that node lost;
            `POST /v1/sessions?continues=`): the events, runs, contrast and dose from that
            node's last checkpoint come first.
        volume: {type: string}
        started: {type: string, format: date-time}
        ended: {type: [string, 'null'], format: date-time}
        end_reason: {type: [string, 'null'], description: 'deleted, idle, shutting down, ...'}
        live: {type: boolean}
        checkpointed:
          type: string
          format: date-time
          description: A live session's checkpoint in the database (its node rewrites it at least every 5 s).
        lost:
          type: boolean
          description: |
            A live session's checkpoint not written for 20 s: its node is gone. Read with `live`
            false and `ended` null; a client may still continue it (`?continues=`).
        duration_s: {type: number, minimum: 0, description: From its start to its end (or now).}
        fluoro_time_s: {type: number, minimum: 0, description: 'Beam-on time, both kinds.'}
        pulses: {type: integer, minimum: 0}
        air_kerma_mgy: {type: number, minimum: 0}
        dap_gy_cm2: {type: number, minimum: 0}
        fluoroscopy:
          description: The pulses while not recording.
          allOf: [{$ref: '#/components/schemas/RecordDose'}]
          type: object
          unevaluatedProperties: false
          required: [events]
          properties:
            events: {type: integer, minimum: 0}
        acquisition:
          description: The pulses while recording (into runs).
          allOf: [{$ref: '#/components/schemas/RecordDose'}]
          type: object
          unevaluatedProperties: false
          required: [events, runs]
          properties:
            events: {type: integer, minimum: 0}
            runs: {type: integer, minimum: 0}
        contrast:
          type: object
          additionalProperties: false
          required: [ml, iodine_mg, injections, vessels]
          properties:
            ml: {type: number, minimum: 0, description: 'Contrast injected: rate_ml_s x duration_s, summed.'}
            iodine_mg: {type: number, minimum: 0}
            injections: {type: integer, minimum: 0}
            vessels:
              type: array
              items:
                type: object
                additionalProperties: false
                required: [label, vessel, injections, ml, iodine_mg]
                properties:
                  label: {type: integer, minimum: 0}
                  vessel: {type: [string, 'null'], description: The label's name where the volume has one.}
                  injections: {type: integer, minimum: 1}
                  ml: {type: number, minimum: 0}
                  iodine_mg: {type: number, minimum: 0}
        devices:
          type: array
          maxItems: 256
          items:
            type: object
            additionalProperties: false
            required: [id, kind, first_used]
            properties:
              id: {type: string}
              kind: {type: string, enum: [guidewire, catheter, coil, stent]}
              first_used: {type: string, format: date-time}
        devices_omitted: {type: integer, minimum: 0}
        events:
          type: array
          maxItems: 4096
          items: {$ref: '#/components/schemas/IrradiationEvent'}
        events_omitted: {type: integer, minimum: 0, description: Events past the first 4096 (in the totals only).}
        runs:
          type: array
          maxItems: 1024
          items: {$ref: '#/components/schemas/RecordRun'}
        dicom:
          description: What its DICOM objects carry (the runs' and the dose report's).
          type: object
          additionalProperties: false
          required: [patient_name, patient_id, birth_date, sex, study_uid, report_series_uid,
                     report_sop_uid, device_observer_uid]
          properties:
            patient_name: {type: string, description: 'TRAINING^PATIENT unless --runs-identity patient.'}
            patient_id: {type: string}
            birth_date: {type: string}
            sex: {type: string}
            study_uid: {type: string, pattern: '^[0-9.]+$', description: The runs' study; the dose report's too.}
            report_series_uid: {type: string, pattern: '^[0-9.]+$'}
            report_sop_uid: {type: string, pattern: '^[0-9.]+$', description: The dose report's instance once the session ended.}
            device_observer_uid: {type: string, pattern: '^[0-9.]+$', description: 'The node that ran it, as its dose report names the X-ray system (new at each start of a node).'}

    IrradiationEvent:
      description: |
        One stretch of beam-on time of one kind: fluoroscopy (not recording), or acquisition into
        one run. A new one begins when the pedal goes down, recording starts or stops, a new run
        begins, or after a second without a pulse (nobody watching). The tube and geometry are
        the means over its pulses (the ABC moves the tube); the angles are its first and last.
      type: object
      allOf: [{$ref: '#/components/schemas/RecordDose'}]
      unevaluatedProperties: false
      required: [event, uid, kind, started, ended, subtraction, cols, rows, primary_deg,
                 secondary_deg, kvp, ma, pulse_ms, al_mm, cu_mm, sid_mm, sod_mm, pulse_rate_hz, run]
      properties:
        event: {type: integer, minimum: 1}
        uid: {type: string, pattern: '^[0-9.]+$', description: Its Irradiation Event UID in the dose report.}
        kind: {type: string, enum: [fluoroscopy, acquisition]}
        started: {type: string, format: date-time, description: Its first pulse.}
        ended: {type: string, format: date-time, description: A pulse period after its last.}
        subtraction: {$ref: '#/components/schemas/SubtractionMode'}
        cols: {type: integer, minimum: 1}
        rows: {type: integer, minimum: 1}
        primary_deg: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
        secondary_deg: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
        kvp: {type: number}
        ma: {type: number}
        pulse_ms: {type: number}
        al_mm: {type: number}
        cu_mm: {type: number}
        sid_mm: {type: number}
        sod_mm: {type: number}
        pulse_rate_hz: {type: number}
        run: {type: [integer, 'null'], description: The run it recorded into (acquisition with frames).}

    RecordRun:
      description: |
        A run in a record: listed when its frames are gone (`stored` false: dropped for the
        budget, or its session ended without --state-dir). Its dose is its events' (every pulse
        while it recorded, rendered or not).
      type: object
      allOf: [{$ref: '#/components/schemas/RecordDose'}]
      unevaluatedProperties: false
      required: [run, started, frames, duration_s, subtraction, masks, cols, rows, primary_deg,
                 secondary_deg, stored, truncated, dicom]
      properties:
        run: {type: integer, minimum: 1}
        started: {type: string, format: date-time}
        frames: {type: integer, minimum: 0}
        duration_s: {type: number, minimum: 0}
        subtraction: {$ref: '#/components/schemas/SubtractionMode'}
        masks: {type: integer, minimum: 0}
        cols: {type: integer, minimum: 1}
        rows: {type: integer, minimum: 1}
        primary_deg: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
        secondary_deg: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
        stored: {type: boolean}
        truncated: {type: boolean}
        dicom:
          type: [string, 'null']
          pattern: '^/v1/records/[^/]+/runs/[0-9]+$'
        recorded_on:
          type: string
          description: A run of the part a continued session carries on, recorded on that node (its file stayed in that node's --state-dir, and went to its PACS); `stored` says whether this node has it.
        series_uid: {type: string, pattern: '^[0-9.]{1,64}$', description: 'Its DICOM file''s Series Instance UID (a PACS finds it by it).'}
        sop_uid: {type: string, pattern: '^[0-9.]{1,64}$', description: Its SOP Instance UID.}

    InjectionEcho:
      description: |
        An accepted `inject` control, echoed (the WebSocket's `injection` event, and a session's
        `injections`): the control's fields with type `injection`, plus where and how it starts.
      type: object
      additionalProperties: false
      required: [type, seq, rate_ml_s, duration_s, concentration_mg_ml, tip_mm, t_s, rendered,
                 vessel_label, blood_flow_ml_s, blood_flow_from, peak_mg_ml]
      properties:
        type: {type: string, const: injection}
        seq: {type: integer, minimum: 0}
        label: {type: integer, minimum: 1, maximum: 255, description: The label the control named (absent when it named none).}
        device: {$ref: '#/components/schemas/DeviceId', description: The catheter it went through.}
        rate_ml_s: {type: number, exclusiveMinimum: 0, maximum: 50}
        duration_s: {type: number, exclusiveMinimum: 0, maximum: 60}
        concentration_mg_ml: {type: number, exclusiveMinimum: 0, maximum: 400}
        tip_mm:
          description: Where it starts, LPS mm (the catheter's tip through a device; the label's mid-vessel voxel for a label alone).
          $ref: '#/components/schemas/Point3'
        t_s: {type: number, minimum: 0, description: Session time it was accepted.}
        rendered: {type: boolean, const: true}
        lumen_fill_s: {type: number, minimum: 0, description: 'Through a catheter, the time its lumen takes to fill before the bolus starts.'}
        vessel_label: {type: integer, minimum: 1, maximum: 255, description: The label at the tip.}
        blood_flow_ml_s: {type: number, exclusiveMinimum: 0, maximum: 500, description: The flow it mixes into.}
        blood_flow_from:
          type: string
          pattern: '^(injection|vessel .+|default: .+)$'
        peak_mg_ml: {type: number, minimum: 0, description: 'Iodine at the bolus''s peak, C R / (R + Q).'}
      allOf:
        - if: {type: object, required: [device]}
          then: {type: object, required: [lumen_fill_s]}
          else: {type: object, not: {required: [lumen_fill_s]}}
