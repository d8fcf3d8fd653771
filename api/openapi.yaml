openapi: 3.0.3
info:
  title: Limner daemon (limnerd) REST API
  version: 0.1.0
  description: |
    Sessions hold one LiDAR map, its cameras and images; processing queues one
    persistent scene job per image plus a merge job. State-changing requests
    (POST, PUT, DELETE) need `Authorization: Bearer <token>` when limnerd runs
    with --token-file. Every error is `{"error": {"code", "message",
    "request_id"}}`; every response carries `X-Request-Id`, the id in the
    daemon's log line for the request. CORS is open (`*`); OPTIONS on any path
    answers the preflight with 204. Upload bodies are raw (not multipart) and
    limited per route, with or without Content-Length (413 past the limit).
    Viewers read a session's map from the tile routes (`/tiles/hierarchy/{key}.bin`
    or `/tiles/hierarchy.json`, `/tiles/nodes/{key}.bin`), which answer 404 `no_tile_store` until the
    session's tile store exists; `GET /` serves the web viewer.
servers:
  - url: http://127.0.0.1:8080
security:
  - {}
  - bearer: []
paths:
  /api/v1/sessions:
    post:
      summary: Create a session
      requestBody:
        required: false
        content:
          application/json:
            schema:
              type: object
              properties:
                name: {type: string, minLength: 1, maxLength: 200, default: session}
      responses:
        '201':
          description: Created; `Location` names the session
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Session'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '413': {$ref: '#/components/responses/TooLarge'}
    get:
      summary: List sessions
      responses:
        '200':
          description: All sessions, oldest first
          content:
            application/json:
              schema:
                type: object
                required: [sessions]
                properties:
                  sessions:
                    type: array
                    items: {$ref: '#/components/schemas/Session'}
  /api/v1/sessions/{sid}:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: Session status with counts and job progress
      responses:
        '200':
          description: The session
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Session'}
        '404': {$ref: '#/components/responses/NotFound'}
    delete:
      summary: Delete a session, cancelling its jobs
      responses:
        '200':
          description: Deleted
          content:
            application/json:
              schema:
                type: object
                properties:
                  id: {type: string}
                  deleted: {type: boolean}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
  /api/v1/sessions/{sid}/map:
    parameters:
      - $ref: '#/components/parameters/sid'
    put:
      summary: Upload the map (streamed, validated with the engine's readers)
      description: |
        The body is the map file. It is streamed to disk (limit --max-map-mb),
        read completely to validate it (truncation, NaN coordinates, a header
        declaring more points than the body, wrong format: 400 naming the
        byte/field), then replaces any previous map. 409 while processing.
      parameters:
        - name: format
          in: query
          required: true
          schema: {type: string, enum: [ply, pcd, las]}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
      responses:
        '200':
          description: Accepted
          content:
            application/json:
              schema:
                type: object
                properties:
                  format: {type: string}
                  points: {type: integer}
                  has_intensity: {type: boolean}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '413': {$ref: '#/components/responses/TooLarge'}
  /api/v1/sessions/{sid}/cameras/{name}:
    parameters:
      - $ref: '#/components/parameters/sid'
      - name: name
        in: path
        required: true
        description: Camera name (letters, digits, '_', '-')
        schema: {type: string}
    put:
      summary: Upload a camera (ROS camera_info YAML)
      requestBody:
        required: true
        content:
          application/x-yaml:
            schema: {type: string}
      responses:
        '200':
          description: Accepted
          content:
            application/json:
              schema:
                type: object
                properties:
                  name: {type: string}
                  width: {type: integer}
                  height: {type: integer}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '413': {$ref: '#/components/responses/TooLarge'}
  /api/v1/sessions/{sid}/trajectory:
    parameters:
      - $ref: '#/components/parameters/sid'
    put:
      summary: Upload the TUM trajectory (timestamp tx ty tz qx qy qz qw of T_world_sensor)
      requestBody:
        required: true
        content:
          text/plain:
            schema: {type: string}
      responses:
        '200':
          description: Accepted
          content:
            application/json:
              schema:
                type: object
                properties:
                  poses: {type: integer}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '413': {$ref: '#/components/responses/TooLarge'}
  /api/v1/sessions/{sid}/extrinsic:
    parameters:
      - $ref: '#/components/parameters/sid'
    put:
      summary: 'Upload the extrinsic guess (YAML: T_sensor_camera: [16 numbers, row-major])'
      requestBody:
        required: true
        content:
          application/x-yaml:
            schema: {type: string}
      responses:
        '200':
          description: Accepted
          content:
            application/json:
              schema:
                type: object
                properties:
                  T_sensor_camera: {$ref: '#/components/schemas/Matrix16'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '413': {$ref: '#/components/responses/TooLarge'}
  /api/v1/sessions/{sid}/images/{filename}:
    parameters:
      - $ref: '#/components/parameters/sid'
      - name: filename
        in: path
        required: true
        description: Plain file name (letters, digits, '.', '_', '-'; no path, no leading dot); 400 otherwise
        schema: {type: string}
    put:
      summary: Upload one image (PNG or JPEG)
      description: |
        The image's index in the session (its report `image_id`) is its
        upload order; uploading the same name again replaces it in place.
        Give `pose` (the coarse T_world_camera) or `timestamp` (interpolated
        in the trajectory at processing). The image must decode, and when its
        camera is known its size must match (else the job fails with the error).
      parameters:
        - name: camera
          in: query
          required: false
          description: The image's camera; may be omitted when the session has one camera
          schema: {type: string}
        - name: timestamp
          in: query
          required: false
          schema: {type: number}
        - name: pose
          in: query
          required: false
          description: tx,ty,tz,qx,qy,qz,qw
          schema: {type: string, example: '1.0,2.0,0.5,0,0,0,1'}
      requestBody:
        required: true
        content:
          image/png:
            schema: {type: string, format: binary}
          image/jpeg:
            schema: {type: string, format: binary}
      responses:
        '200':
          description: Accepted
          content:
            application/json:
              schema:
                type: object
                properties:
                  filename: {type: string}
                  camera: {type: string}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '413': {$ref: '#/components/responses/TooLarge'}
  /api/v1/sessions/{sid}/process:
    parameters:
      - $ref: '#/components/parameters/sid'
    post:
      summary: Queue one scene job per image plus the merge job
      requestBody:
        required: false
        content:
          application/json:
            schema:
              type: object
              properties:
                refine: {type: boolean, default: true}
                merge: {type: string, enum: [reliability, first, mean], default: reliability}
      responses:
        '202':
          description: Queued
          content:
            application/json:
              schema:
                type: object
                properties:
                  id: {type: string}
                  run: {type: integer}
                  jobs: {type: integer}
                  refine: {type: boolean}
                  merge: {type: string}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
  /api/v1/sessions/{sid}/jobs:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: The current run's jobs
      responses:
        '200':
          description: Jobs in queue order
          content:
            application/json:
              schema:
                type: object
                required: [jobs]
                properties:
                  jobs:
                    type: array
                    items: {$ref: '#/components/schemas/Job'}
        '404': {$ref: '#/components/responses/NotFound'}
  /api/v1/sessions/{sid}/images:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: The report of the last finished run (SPEC "Report")
      description: Before a run finished, the uploaded images with `job_state` and `final` false.
      responses:
        '200':
          description: The report
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Report'}
        '404': {$ref: '#/components/responses/NotFound'}
  /api/v1/sessions/{sid}/export:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: Stream the colored map
      description: |
        ply is the SPEC's colored.ply, byte for byte what `limner colorize`
        writes for the same bundle. pcd is binary PCD with fields x y z rgb
        source_index image_id score. las is LAS 1.4 point format 7 (1 mm
        scale, RGB) with source_index (u32), image_id (i32) and score (f32)
        as Extra Bytes. Range requests are answered with 206 (416 past the end).
      parameters:
        - name: format
          in: query
          required: false
          schema: {type: string, enum: [ply, pcd, las], default: ply}
      responses:
        '200':
          description: The colored map
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        '206': {$ref: '#/components/responses/PartialContent'}
        '416': {$ref: '#/components/responses/RangeNotSatisfiable'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
  /api/v1/sessions/{sid}/points/{source_index}/provenance:
    parameters:
      - $ref: '#/components/parameters/sid'
      - name: source_index
        in: path
        required: true
        schema: {type: integer, minimum: 0}
    get:
      summary: A point, every color candidate and which one was chosen
      responses:
        '200':
          description: Provenance
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Provenance'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
  /api/v1/sessions/{sid}/points/nearest:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: The map point nearest to (x, y, z) (world frame)
      parameters:
        - {name: x, in: query, required: true, schema: {type: number}}
        - {name: y, in: query, required: true, schema: {type: number}}
        - {name: z, in: query, required: true, schema: {type: number}}
      responses:
        '200':
          description: The nearest point
          content:
            application/json:
              schema:
                type: object
                properties:
                  source_index: {type: integer}
                  position: {$ref: '#/components/schemas/Vector3'}
                  distance: {type: number}
        '400': {$ref: '#/components/responses/BadRequest'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
  /api/v1/sessions/{sid}/tiles/hierarchy.json:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: The LOD octree of the session's map (Potree-like, EPT keys D-X-Y-Z)
      description: |
        The cube over the map (root spacing = cube_size / grid, halving per
        level) and every node: key, point count, tight world bounds, child
        keys and `version`, which changes whenever the colors of a tile the
        node covers change (so a viewer polling this while the session
        processes refetches exactly the changed nodes). Node points add up:
        a node holds the points that none of its ancestors hold. ETag +
        `Cache-Control: no-cache`; If-None-Match answers 304. gzip when
        accepted.
      responses:
        '200':
          description: The hierarchy
          headers:
            ETag: {schema: {type: string}}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/TileHierarchy'}
        '206': {$ref: '#/components/responses/PartialContent'}
        '416': {$ref: '#/components/responses/RangeNotSatisfiable'}
        '304': {description: Not modified (If-None-Match matched)}
        '404':
          description: Unknown session, or `no_tile_store` ("session has no tile store yet"), or `no_lod`
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Error'}
  /api/v1/sessions/{sid}/tiles/hierarchy/{key}.bin:
    parameters:
      - $ref: '#/components/parameters/sid'
      - name: key
        in: path
        required: true
        description: A chunk root, a node key D-X-Y-Z with D a multiple of 4 (start with 0-0-0-0)
        schema: {type: string, pattern: '^[0-9]+-[0-9]+-[0-9]+-[0-9]+$'}
    get:
      summary: One chunk of the LOD octree (what the viewer loads instead of hierarchy.json)
      description: |
        hierarchy.json lists every node (3.6 MB for a 100 M point map); a
        chunk holds the nodes of 5 levels below a chunk root (depth D to D +
        4), as Potree 2.0's hierarchy.bin does. Nodes of the last level that
        have children are proxies: their children come in the chunk rooted
        at them (which repeats them as its first record). A viewer loads
        0-0-0-0 and fetches a proxy's chunk only when it refines that node.
        Little endian. Header (88 bytes): `char magic[4] = "LMH1"`, `u32 n`
        (records), `u32 record_bytes = 40`, `u32 header_bytes = 88`,
        `f64 cube_origin[3]`, `f64 cube_size`, `u32 grid` (root spacing =
        cube_size / grid), `u32 levels = 4`, `u64 identity` (of the ingest;
        changes on re-ingest), `u64 points` (whole map), `u32 nodes` (whole
        map), `u32 tiles`, `u32 colored_tiles`, `u32 reserved`. Then n
        records of 40 bytes, breadth first from the root, each node's
        children in increasing octant order (octant = (x & 1) << 2 | (y & 1)
        << 1 | (z & 1)), so keys follow from the root key and the masks:
        `u8 type` (0 inner, 1 leaf, 2 proxy), `u8 child_mask`,
        `u16 reserved`, `u32 points`, `u64 version` (as 16 hex digits: the
        node's `version` in hierarchy.json and the `v` of its node URL),
        `f32 bounds[6]` (tight bounds relative to cube_origin: min xyz, max
        xyz). ETag (of the content: versions change while the session
        processes) + `Cache-Control: no-cache`; If-None-Match answers 304.
        gzip when accepted and it pays.
      responses:
        '200':
          description: The chunk
          headers:
            ETag: {schema: {type: string}}
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        '206': {$ref: '#/components/responses/PartialContent'}
        '416': {$ref: '#/components/responses/RangeNotSatisfiable'}
        '304': {description: Not modified (If-None-Match matched)}
        '400': {$ref: '#/components/responses/BadRequest'}
        '404':
          description: Unknown session, `no_tile_store`, `no_lod`, or `not_found` (no node has the key, or its depth is not a multiple of 4)
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Error'}
  /api/v1/sessions/{sid}/tiles/nodes/{key}.bin:
    parameters:
      - $ref: '#/components/parameters/sid'
      - name: key
        in: path
        required: true
        description: Node key D-X-Y-Z from hierarchy.json or a hierarchy chunk
        schema: {type: string, pattern: '^[0-9]+-[0-9]+-[0-9]+-[0-9]+$'}
    get:
      summary: One LOD node's points, compact binary, colored in one merge mode
      description: |
        Little endian. Header (64 bytes): `char magic[4] = "LMN1"`, `u32 n`,
        `u32 flags` (bit 0: some point colored), `u32 header_bytes = 64`,
        `f64 origin[3]` (the node cube's minimum corner, world frame),
        `f64 scale`, `u32 colored`, `u32 reserved[3]`. Then, each array
        starting at a multiple of 4 bytes (zero padded): `u16 q[3n]`
        (position = origin + q * scale, i.e. relative to the node so
        UTM-sized maps keep mm precision in float32), `u8 rgb[3n]`
        (uncolored points: intensity gray), `u16 image_id[n]` (index into
        the report's images; 65535 = not colored), `u8 score[n]` (score *
        255), `u32 source_index[n]`. 16 bytes a point. The score heat map
        and source-image views are derived from score and image_id by the
        client. Strong ETag per node version and mode; If-None-Match answers
        304. With `v` equal to the node's current version (hierarchy.json)
        the answer is `Cache-Control: public, max-age=31536000, immutable`,
        otherwise `no-cache`. gzip (Content-Encoding) when accepted and at
        least 10 % smaller; Range requests get 206 on the identity bytes.
        Encoded nodes are cached in memory (LRU, 64 MiB per session).
        Nodes above the tile level (they span many tiles; the root spans
        all) are built into files in the session's store after every merge
        (DIR/sessions/SID/store/nodes/KEY.MODE.VERSION.lmn) and served from
        them, so the first frame of a big map reads no tiles; a coarse node
        whose colors changed since is encoded once and its file replaced.
      parameters:
        - name: mode
          in: query
          required: false
          schema: {type: string, enum: [reliability, first, mean], default: reliability}
        - name: v
          in: query
          required: false
          description: The node version from hierarchy.json (makes the URL cacheable)
          schema: {type: string}
      responses:
        '200':
          description: The node
          headers:
            ETag: {schema: {type: string}}
            X-Node-Points: {schema: {type: integer}}
            X-Node-Source:
              description: "`file` when served from a node file built at merge, `encoded` when encoded from the tiles"
              schema: {type: string, enum: [file, encoded]}
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        '206': {$ref: '#/components/responses/PartialContent'}
        '416': {$ref: '#/components/responses/RangeNotSatisfiable'}
        '304': {description: Not modified (If-None-Match matched)}
        '400': {$ref: '#/components/responses/BadRequest'}
        '404': {$ref: '#/components/responses/NotFound'}
  /api/v1/sessions/{sid}/potree/metadata.json:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: "The session in the Potree 2.0 layout, metadata.json"
      description: |
        So existing Potree (2.0) viewers open a session: point them at this
        URL. `encoding` DEFAULT, attributes `position` (int32 x 3; world =
        offset + value * scale, scale 0.001, offset = the octree cube's
        minimum corner) and `rgb` (uint16 x 3, the 8-bit colors * 257);
        `hierarchy.stepSize` 4. Fixed per ingest; ETag + no-cache.
      responses:
        '200':
          description: Potree 2.0 metadata
          content:
            application/json:
              schema: {type: object}
        '304': {description: Not modified (If-None-Match matched)}
        '404': {$ref: '#/components/responses/NotFound'}
  /api/v1/sessions/{sid}/potree/hierarchy.bin:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: "The session in the Potree 2.0 layout, hierarchy.bin"
      description: |
        Potree 2.0 records of 22 bytes (`u8 type` 0 inner / 1 leaf / 2 proxy,
        `u8 child_mask`, `u32 num_points`, `u64 byte_offset`, `u64 byte_size`),
        in the chunks of `/tiles/hierarchy/{key}.bin` (the first chunk,
        `firstChunkSize` bytes at offset 0, is the root's). A proxy's offset
        and size address its chunk here; other nodes' address their points
        in octree.bin. Range requests get 206. Fixed per ingest.
      responses:
        '200':
          description: hierarchy.bin
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        '206': {$ref: '#/components/responses/PartialContent'}
        '416': {$ref: '#/components/responses/RangeNotSatisfiable'}
        '304': {description: Not modified (If-None-Match matched)}
        '404': {$ref: '#/components/responses/NotFound'}
  /api/v1/sessions/{sid}/potree/octree.bin:
    parameters:
      - $ref: '#/components/parameters/sid'
    get:
      summary: "The session in the Potree 2.0 layout, octree.bin"
      description: |
        The nodes in the order of the node table, 18 bytes a point (int32
        x y z, uint16 r g b, interleaved), encoded from the current colors
        in `mode` as they are read: Potree asks for one node per Range
        request (206); without Range the whole map streams (18 bytes a
        point). `Cache-Control: no-cache` (colors change while processing).
      parameters:
        - name: mode
          in: query
          required: false
          schema: {type: string, enum: [reliability, first, mean], default: reliability}
      responses:
        '200':
          description: octree.bin
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        '206': {$ref: '#/components/responses/PartialContent'}
        '416': {$ref: '#/components/responses/RangeNotSatisfiable'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '404': {$ref: '#/components/responses/NotFound'}
  /api/v1/sessions/{sid}/images/{name}/crop:
    parameters:
      - $ref: '#/components/parameters/sid'
      - name: name
        in: path
        required: true
        description: The image's upload file name
        schema: {type: string}
    get:
      summary: A crop of a source image around one pixel, the pixel marked
      description: |
        size x size source pixels centred on (u, v) (OpenCV pixel
        coordinates, as in provenance `pixel`), each drawn as zoom x zoom
        pixels, the pixel ringed and cross-haired in red; outside the image
        is gray. For the viewer's provenance panel.
      parameters:
        - {name: u, in: query, required: true, schema: {type: number}}
        - {name: v, in: query, required: true, schema: {type: number}}
        - {name: size, in: query, required: false, schema: {type: integer, minimum: 8, maximum: 512, default: 64}}
        - {name: zoom, in: query, required: false, schema: {type: integer, minimum: 1, maximum: 16, default: 4}}
        - {name: format, in: query, required: false, schema: {type: string, enum: [png, jpeg], default: png}}
      responses:
        '200':
          description: The crop
          content:
            image/png:
              schema: {type: string, format: binary}
            image/jpeg:
              schema: {type: string, format: binary}
        '400': {$ref: '#/components/responses/BadRequest'}
        '404': {$ref: '#/components/responses/NotFound'}
  /healthz:
    get:
      summary: Liveness
      responses:
        '200': {$ref: '#/components/responses/Health'}
  /api/v1/healthz:
    get:
      summary: Liveness (same as /healthz)
      responses:
        '200': {$ref: '#/components/responses/Health'}
  /metrics:
    get:
      summary: Prometheus text format
      description: |
        limnerd_http_requests_total{route,method,status},
        limnerd_http_request_duration_seconds (histogram by route),
        limnerd_jobs{state}, limnerd_points_colored, limnerd_sessions.
      responses:
        '200': {$ref: '#/components/responses/Metrics'}
  /api/v1/metrics:
    get:
      summary: Prometheus text format (same as /metrics)
      responses:
        '200': {$ref: '#/components/responses/Metrics'}
  /:
    get:
      summary: The web viewer; `?session=SID` opens that session
      description: |
        web/ built into limnerd's --web-dir (default: web/dist of the source
        tree beside the binary). Without a built viewer, a plain page listing
        the sessions and saying how to build it.
      parameters:
        - name: session
          in: query
          required: false
          schema: {type: string}
      responses:
        '200':
          description: HTML
          content:
            text/html:
              schema: {type: string}
  /assets/{filename}:
    parameters:
      - name: filename
        in: path
        required: true
        schema: {type: string}
    get:
      summary: The viewer's bundle (JavaScript, CSS, source map), gzip when accepted
      responses:
        '200':
          description: The file
          content:
            application/javascript:
              schema: {type: string}
            text/css:
              schema: {type: string}
        '404': {$ref: '#/components/responses/NotFound'}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  parameters:
    sid:
      name: sid
      in: path
      required: true
      description: Session id (16 hex digits)
      schema: {type: string}
  responses:
    BadRequest:
      description: Bad input; the message names the file, field, line or byte
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    Unauthorized:
      description: Missing or wrong bearer token
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    NotFound:
      description: Unknown session, point or route
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    Conflict:
      description: The session's state forbids this now (processing, no result yet, or another map upload or run start under way)
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    PartialContent:
      description: |
        The one byte range asked for (`Range: bytes=FIRST-LAST`, `FIRST-` or
        `-SUFFIX`), with `Content-Range: bytes FIRST-LAST/SIZE`. Several
        ranges in one request are answered with the whole body and 200.
      content:
        application/octet-stream:
          schema: {type: string, format: binary}
    RangeNotSatisfiable:
      description: |
        The range starts past the end (`Content-Range: bytes */SIZE`) or the
        Range header is malformed
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    TooLarge:
      description: The body exceeds the route's limit
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    Health:
      description: Alive
      content:
        application/json:
          schema:
            type: object
            properties:
              status: {type: string, enum: [ok]}
    Metrics:
      description: Metrics
      content:
        text/plain:
          schema: {type: string}
  schemas:
    TileHierarchy:
      type: object
      required: [format, identity, geometry, points, nodes]
      properties:
        format: {type: integer, description: node binary format version (1)}
        identity: {type: string, description: changes when the store is re-ingested}
        geometry:
          type: object
          properties:
            cube_origin: {$ref: '#/components/schemas/Vector3'}
            cube_size: {type: number}
            spacing: {type: number, description: root spacing = cube_size / grid}
            grid: {type: integer}
            tile_depth: {type: integer, description: depth at which a node is one store tile}
        points: {type: integer}
        tiles: {type: integer}
        colored_tiles: {type: integer}
        per_mode_colors: {type: boolean, description: first/mean are merged from stored candidates}
        modes: {type: array, items: {type: string}}
        nodes:
          type: array
          items:
            type: object
            properties:
              key: {type: string, description: D-X-Y-Z}
              points: {type: integer}
              bounds: {type: array, items: {type: number}, minItems: 6, maxItems: 6, description: 'min x y z, max x y z (world)'}
              children: {type: array, items: {type: string}}
              version: {type: string}
    Error:
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, message]
          properties:
            code: {type: string, example: bad_request}
            message: {type: string}
            request_id: {type: string}
    Vector3:
      type: array
      items: {type: number}
      minItems: 3
      maxItems: 3
    Matrix16:
      type: array
      description: 4x4 row-major
      items: {type: number}
      minItems: 16
      maxItems: 16
    Session:
      type: object
      required: [id, name, state, jobs]
      properties:
        id: {type: string}
        name: {type: string}
        created: {type: number, description: Unix time}
        state: {type: string, enum: [empty, ready, processing, done, failed]}
        map:
          nullable: true
          type: object
          properties:
            format: {type: string}
            points: {type: integer}
        points: {type: integer}
        cameras:
          type: array
          items:
            type: object
            properties:
              name: {type: string}
              width: {type: integer}
              height: {type: integer}
        images: {type: integer, description: number of uploaded images}
        has_trajectory: {type: boolean}
        has_extrinsic: {type: boolean}
        run: {type: integer, description: processing runs started}
        jobs:
          type: object
          properties:
            queued: {type: integer}
            running: {type: integer}
            done: {type: integer}
            failed: {type: integer}
            total: {type: integer}
        progress: {type: number, minimum: 0, maximum: 1}
        colored: {type: integer}
        error: {type: string, description: why the merge failed}
    Job:
      type: object
      required: [id, state]
      properties:
        id: {type: integer}
        kind: {type: string, enum: [image, merge]}
        state: {type: string, enum: [queued, running, done, failed]}
        progress: {type: number}
        error: {type: string, nullable: true}
        image: {type: string}
        image_index: {type: integer}
        run: {type: integer}
        attempts: {type: integer, description: 2+ when a restart re-ran it}
        created: {type: number}
        started: {type: number}
        finished: {type: number}
    ReportImage:
      type: object
      required: [name, status]
      properties:
        name: {type: string}
        camera: {type: string}
        status: {type: string, enum: [refined, coarse, failed]}
        message: {type: string}
        T_world_camera: {$ref: '#/components/schemas/Matrix16'}
        T_world_camera_coarse: {$ref: '#/components/schemas/Matrix16'}
        reprojection_error_px: {type: number}
        points_colored: {type: integer}
        scene_points: {type: integer}
        candidates: {type: integer}
        exposure_gain: {type: number}
        time_ms: {type: number}
        alignment:
          type: object
          description: >-
            what the refinement saw and decided: status, method ("edges" for the
            edge and photometric stages, "road" for the road-structure fallback,
            empty when kept coarse), reason, scores, counts, times, and when the
            fallback ran a road object (accepted, reason, score, score_start,
            distinct_basin_score, paint_ncc, pole_z, roll_image_deg,
            roll_pose_deg, ground_points, pole_points, vertical_segments, time_ms)
        joint:
          type: object
          description: >-
            the joint photometric step across overlapping images (present when
            the image took part: it moved, or lent its colors to one that did);
            an image kept coarse by its own alignment and accepted here is
            "refined" with a message naming the step
          properties:
            joined: {type: boolean, description: took part (enough shared points)}
            accepted: {type: boolean, description: its pose was replaced}
            reason: {type: string, description: why not accepted (empty when accepted)}
            shared_points: {type: integer}
            neighbours: {type: integer, description: images it shares >= 20 sampled points with}
            residual_before: {type: number, description: robust RMS gray difference at the start}
            residual_after: {type: number}
            correlation: {type: number, description: of its gray with the others' colors at the end}
            moved_deg: {type: number}
            moved_m: {type: number}
            moved_px: {type: number, description: median image displacement}
        job_state: {type: string, description: only before the run finished}
    Report:
      type: object
      required: [images]
      properties:
        images:
          type: array
          items: {$ref: '#/components/schemas/ReportImage'}
        points: {type: integer}
        colored: {type: integer}
        merge: {type: string}
        final: {type: boolean, description: false before the run finished}
    Candidate:
      type: object
      properties:
        image_id: {type: integer}
        image: {type: string}
        pixel: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
        color: {type: array, items: {type: integer}, description: as sampled}
        color_compensated: {type: array, items: {type: integer}, description: after exposure gain}
        exposure_gain: {type: number}
        incidence_deg: {type: number}
        range_m: {type: number}
        reprojection_error_px: {type: number}
        score: {type: number}
        at_depth_edge: {type: boolean}
        near_border: {type: boolean}
        chosen: {type: boolean}
    Provenance:
      type: object
      properties:
        source_index: {type: integer}
        position: {$ref: '#/components/schemas/Vector3'}
        rgb: {type: array, items: {type: integer}, description: the exported color}
        image_id: {type: integer, description: -1 when not colored}
        image: {type: string, nullable: true}
        score: {type: number}
        merge: {type: string}
        candidates:
          type: array
          items: {$ref: '#/components/schemas/Candidate'}
