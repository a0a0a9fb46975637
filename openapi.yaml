components:
  schemas:
    BlockScaleOut:
      additionalProperties: false
      description: The scale of one block in a calibration.
      properties:
        floor:
          description: Smallest unit the block is measured in (raw units).
          title: Floor
          type: number
        mean_distance:
          description: Mean pairwise distance of the block over the collection (raw units).
          title: Mean Distance
          type: number
        name:
          title: Name
          type: string
        scale:
          description: Multiplier of the block's entries in the searched metric.
          title: Scale
          type: number
        start:
          minimum: 0.0
          title: Start
          type: integer
        stop:
          minimum: 0.0
          title: Stop
          type: integer
      required:
      - name
      - start
      - stop
      - scale
      - mean_distance
      - floor
      title: BlockScaleOut
      type: object
    Body_searchByMesh:
      properties:
        collection:
          default: default
          description: Collection searched.
          pattern: ^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$
          title: Collection
          type: string
        file:
          contentMediaType: application/octet-stream
          description: 'The query mesh: an OBJ, PLY, STL or OFF surface, or a Medit, Gmsh or legacy VTK
            tetrahedral solid.'
          format: binary
          title: File
          type: string
        k:
          default: 10
          description: Number of neighbours.
          maximum: 100.0
          minimum: 1.0
          title: K
          type: integer
        kind:
          $ref: '#/components/schemas/DescriptorKind'
          default: blocks
          description: Descriptor kind.
      required:
      - file
      title: Body_searchByMesh
      type: object
    Body_uploadMesh:
      properties:
        collection:
          default: default
          description: Collection the mesh belongs to.
          pattern: ^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$
          title: Collection
          type: string
        file:
          contentMediaType: application/octet-stream
          description: 'The mesh file: OBJ, PLY, STL or OFF surfaces, or Medit .mesh, Gmsh .msh or legacy
            VTK tetrahedral solids (format sniffed from the content).'
          format: binary
          title: File
          type: string
        label:
          anyOf:
          - maxLength: 255
            type: string
          - type: 'null'
          description: Class label, for benchmarks.
          title: Label
        name:
          anyOf:
          - maxLength: 255
            type: string
          - type: 'null'
          description: 'Display name (default: the file name).'
          title: Name
      required:
      - file
      title: Body_uploadMesh
      type: object
    CalibrationOut:
      additionalProperties: false
      description: The calibrated metric of one descriptor kind in a collection.
      properties:
        blocks:
          items:
            $ref: '#/components/schemas/BlockScaleOut'
          title: Blocks
          type: array
        collection:
          title: Collection
          type: string
        config_hash:
          title: Config Hash
          type: string
        frozen:
          description: 'Frozen: recomputed only by `phasedna calibrate`.'
          title: Frozen
          type: boolean
        kind:
          $ref: '#/components/schemas/DescriptorKind'
        method:
          title: Method
          type: string
        n_meshes:
          description: Meshes it was measured on.
          minimum: 0.0
          title: N Meshes
          type: integer
        version:
          description: 'Grows with every recomputation; 0: the default.'
          minimum: 0.0
          title: Version
          type: integer
      required:
      - collection
      - kind
      - config_hash
      - version
      - n_meshes
      - frozen
      - method
      - blocks
      title: CalibrationOut
      type: object
    CalibrationsOut:
      additionalProperties: false
      description: The calibration of every calibrated kind of a collection.
      properties:
        calibrations:
          items:
            $ref: '#/components/schemas/CalibrationOut'
          title: Calibrations
          type: array
        collection:
          title: Collection
          type: string
        freeze_meshes:
          description: From this many meshes on a calibration is frozen.
          title: Freeze Meshes
          type: integer
        min_meshes:
          description: Below this many meshes the default (scale 1) is used.
          title: Min Meshes
          type: integer
      required:
      - collection
      - min_meshes
      - freeze_meshes
      - calibrations
      title: CalibrationsOut
      type: object
    CollectionListOut:
      additionalProperties: false
      description: Every collection that holds meshes, by name.
      properties:
        collections:
          items:
            $ref: '#/components/schemas/CollectionOut'
          title: Collections
          type: array
        total:
          description: Number of meshes over all collections.
          minimum: 0.0
          title: Total
          type: integer
      required:
      - collections
      - total
      title: CollectionListOut
      type: object
    CollectionOut:
      additionalProperties: false
      description: A collection that holds meshes.
      properties:
        n_meshes:
          description: Number of meshes in it.
          minimum: 1.0
          title: N Meshes
          type: integer
        name:
          title: Name
          type: string
      required:
      - name
      - n_meshes
      title: CollectionOut
      type: object
    ConfigOut:
      additionalProperties: false
      description: The descriptor configuration the service computes with.
      properties:
        config:
          additionalProperties: true
          description: The DescriptorConfig as JSON.
          title: Config
          type: object
        config_hash:
          title: Config Hash
          type: string
        default_kind:
          $ref: '#/components/schemas/DescriptorKind'
          description: The kind the routes use when none is given (listed first by the page).
        kinds:
          items:
            $ref: '#/components/schemas/DescriptorKind'
          title: Kinds
          type: array
        version:
          description: Descriptor config version.
          title: Version
          type: string
      required:
      - version
      - config_hash
      - config
      - kinds
      - default_kind
      title: ConfigOut
      type: object
    CurveOut:
      additionalProperties: false
      description: A polyline of a zero set.
      properties:
        closed:
          title: Closed
          type: boolean
        points:
          items:
            items:
              type: number
            type: array
          title: Points
          type: array
      required:
      - points
      - closed
      title: CurveOut
      type: object
    CutOut:
      additionalProperties: false
      description: A homology generator as a path of vertex indices.
      properties:
        closed:
          description: A closed loop (True) or a boundary-to-boundary arc.
          title: Closed
          type: boolean
        component:
          anyOf:
          - type: integer
          - type: 'null'
          description: The connected component it lies on.
          title: Component
        vertices:
          items:
            type: integer
          title: Vertices
          type: array
      required:
      - vertices
      - closed
      title: CutOut
      type: object
    CycleOut:
      additionalProperties: false
      description: Zero set of the first eigenfunction of one real bundle (paper §4.5).
      properties:
        component:
          anyOf:
          - type: integer
          - type: 'null'
          description: The connected component it lies on.
          title: Component
        curves:
          items:
            $ref: '#/components/schemas/CurveOut'
          title: Curves
          type: array
        eigenvalue:
          title: Eigenvalue
          type: number
        homology_class:
          description: The Z_2 class in the basis of the cuts.
          items:
            type: integer
          title: Homology Class
          type: array
        length:
          title: Length
          type: number
        parity:
          description: Measured intersection parity with each cut.
          items:
            type: integer
          title: Parity
          type: array
        phases:
          description: 0 or π per generator.
          items:
            type: number
          title: Phases
          type: array
      required:
      - phases
      - homology_class
      - parity
      - eigenvalue
      - length
      - curves
      title: CycleOut
      type: object
    DescriptorBlock:
      additionalProperties: false
      description: One named slice of a descriptor vector (``solver.blocks``).
      properties:
        calibrated:
          description: Whether the collection's calibration scales it.
          title: Calibrated
          type: boolean
        meaning:
          description: What the entries are.
          title: Meaning
          type: string
        name:
          description: Block name; the same name is the same quantity in every kind.
          title: Name
          type: string
        start:
          description: First index of the block in the vector.
          minimum: 0.0
          title: Start
          type: integer
        stop:
          description: One past its last index.
          minimum: 0.0
          title: Stop
          type: integer
      required:
      - name
      - start
      - stop
      - meaning
      - calibrated
      title: DescriptorBlock
      type: object
    DescriptorKind:
      description: 'Descriptor vectors stored per mesh.


        ``shapedna``: first eigenvalues of the ordinary Laplace-Beltrami operator (phase 0), scale

        normalised; ``ext_shapedna``: the same over the whole phase grid; ``hks`` / ``ext_hks``: global

        heat-kernel-signature features at phase 0 / over the grid; ``canon_shapedna`` /

        ``canon_hks``: plain Shape-DNA / HKS with the handle conductances and the

        spectra twisted across the cheapest handles at fixed weights, functions of the shape alone

        (no choice of homology generators enters); ``blocks`` (the default): plain Shape-DNA, HKS,

        conductances, twisted spectra and the handle count, searched under the collection''s

        calibration (each block divided by its mean pairwise distance over the collection;

        bench/README.md, "Retrieval").'
      enum:
      - shapedna
      - ext_shapedna
      - hks
      - ext_hks
      - canon_shapedna
      - canon_hks
      - blocks
      title: DescriptorKind
      type: string
    DescriptorOut:
      additionalProperties: false
      description: 'A stored descriptor vector, as computed (the raw vector: a calibrated kind is searched

        after the collection''s calibration scales each block, ``GET

        /v1/collections/{name}/calibration``).'
      properties:
        blocks:
          description: The named blocks the vector is made of, in order.
          items:
            $ref: '#/components/schemas/DescriptorBlock'
          title: Blocks
          type: array
        config_hash:
          description: Hash of the DescriptorConfig that produced it.
          title: Config Hash
          type: string
        kind:
          $ref: '#/components/schemas/DescriptorKind'
        length:
          minimum: 0.0
          title: Length
          type: integer
        mesh_id:
          title: Mesh Id
          type: string
        vector:
          items:
            type: number
          title: Vector
          type: array
      required:
      - mesh_id
      - kind
      - config_hash
      - length
      - vector
      title: DescriptorOut
      type: object
    EigenfunctionOut:
      additionalProperties: false
      description: A complex eigenfunction of the bundle Laplacian at one phase vector.
      properties:
        cuts:
          items:
            $ref: '#/components/schemas/CutOut'
          title: Cuts
          type: array
        eigenvalue:
          title: Eigenvalue
          type: number
        imag:
          items:
            type: number
          title: Imag
          type: array
        index:
          title: Index
          type: integer
        modulus:
          items:
            type: number
          title: Modulus
          type: array
        n_components:
          anyOf:
          - type: integer
          - type: 'null'
          description: Connected components of the mesh.
          title: N Components
        n_vertices:
          title: N Vertices
          type: integer
        phase:
          description: arg f per vertex, in (-π, π].
          items:
            type: number
          title: Phase
          type: array
        phases:
          description: Phase across each generator, shortest first.
          items:
            type: number
          title: Phases
          type: array
        real:
          items:
            type: number
          title: Real
          type: array
        zero_modes:
          anyOf:
          - type: integer
          - type: 'null'
          description: 'How many of the lowest eigenvalues vanish at these phases: one per component on
            which the bundle is trivial (eigenfunctions 0 .. zero_modes - 1 are constants on their components,
            and any mix of them is one).'
          title: Zero Modes
        zeros:
          $ref: '#/components/schemas/ZerosOut'
      required:
      - index
      - phases
      - eigenvalue
      - n_vertices
      - real
      - imag
      - modulus
      - phase
      - zeros
      - cuts
      title: EigenfunctionOut
      type: object
    GeometryOut:
      additionalProperties: false
      description: 'A triangle mesh as flat arrays (a solid: its boundary surface).'
      properties:
        faces:
          description: Three vertex indices per triangle, concatenated.
          items:
            type: integer
          title: Faces
          type: array
        kind:
          description: '''surface'' or ''solid''.'
          title: Kind
          type: string
        n_faces:
          title: N Faces
          type: integer
        n_vertices:
          title: N Vertices
          type: integer
        vertices:
          description: x, y, z of each vertex, concatenated.
          items:
            type: number
          title: Vertices
          type: array
      required:
      - kind
      - n_vertices
      - n_faces
      - vertices
      - faces
      title: GeometryOut
      type: object
    HealthOut:
      additionalProperties: false
      description: 'Liveness: the database reads and writes; the workers and the queue.'
      properties:
        database_writable:
          default: true
          description: The database took a (rolled back) write just now.
          title: Database Writable
          type: boolean
        process:
          anyOf:
          - type: integer
          - type: 'null'
          description: Process id of the HTTP process that answered (one of several with `phasedna serve
            --processes N`).
          title: Process
        queued:
          default: 0
          description: Jobs waiting for a worker.
          minimum: 0.0
          title: Queued
          type: integer
        running:
          default: 0
          description: Jobs being computed.
          minimum: 0.0
          title: Running
          type: integer
        status:
          description: '''ok'', or ''degraded'' when fewer workers than configured are alive (uploads
            are still accepted and queued).'
          enum:
          - ok
          - degraded
          title: Status
          type: string
        version:
          description: phasedna package version.
          title: Version
          type: string
        workers_alive:
          anyOf:
          - minimum: 0.0
            type: integer
          - type: 'null'
          description: 'Worker processes alive now (null: none run here).'
          title: Workers Alive
        workers_expected:
          default: 0
          description: 'Worker processes this server runs (0: workers run apart).'
          minimum: 0.0
          title: Workers Expected
          type: integer
      required:
      - status
      - version
      title: HealthOut
      type: object
    JobOut:
      additionalProperties: false
      description: A descriptor-computation job.
      properties:
        attempts:
          minimum: 0.0
          title: Attempts
          type: integer
        created_at:
          title: Created At
          type: string
        error_code:
          anyOf:
          - type: string
          - type: 'null'
          description: Set when status is 'failed'.
          title: Error Code
        error_message:
          anyOf:
          - type: string
          - type: 'null'
          description: Set when status is 'failed'.
          title: Error Message
        id:
          title: Id
          type: string
        mesh_id:
          title: Mesh Id
          type: string
        status:
          enum:
          - queued
          - running
          - done
          - failed
          title: Status
          type: string
        updated_at:
          title: Updated At
          type: string
      required:
      - id
      - mesh_id
      - status
      - attempts
      - error_code
      - error_message
      - created_at
      - updated_at
      title: JobOut
      type: object
    MeshListOut:
      additionalProperties: false
      description: One page of meshes, newest first.
      properties:
        items:
          items:
            $ref: '#/components/schemas/MeshOut'
          title: Items
          type: array
        limit:
          minimum: 1.0
          title: Limit
          type: integer
        offset:
          minimum: 0.0
          title: Offset
          type: integer
        total:
          description: Number of meshes matching the filters.
          minimum: 0.0
          title: Total
          type: integer
      required:
      - items
      - total
      - offset
      - limit
      title: MeshListOut
      type: object
    MeshOut:
      additionalProperties: false
      description: A stored mesh and the state of its descriptor computation.
      properties:
        collection:
          title: Collection
          type: string
        created_at:
          description: ISO 8601 timestamp (UTC).
          title: Created At
          type: string
        format:
          description: 'Sniffed file format: obj, ply, stl or off; medit, gmsh or vtk for a tetrahedral
            solid.'
          title: Format
          type: string
        id:
          description: Mesh id (32 hex digits).
          title: Id
          type: string
        job_id:
          anyOf:
          - type: string
          - type: 'null'
          description: Id of the job computing the descriptors.
          title: Job Id
        label:
          anyOf:
          - type: string
          - type: 'null'
          title: Label
        name:
          title: Name
          type: string
        repairs:
          additionalProperties:
            type: integer
          description: What the loader repaired in the file's mesh, name -> count (merged_vertices, unreferenced_vertices,
            repeated_vertex_faces, duplicate_faces, opposite_face_pairs, split_vertices, flipped_faces,
            zero_area_faces, small_components); empty when the mesh is used as stored.
          title: Repairs
          type: object
        sha256:
          description: SHA-256 of the uploaded bytes (hex).
          title: Sha256
          type: string
        size_bytes:
          minimum: 0.0
          title: Size Bytes
          type: integer
        status:
          description: State of the descriptor computation.
          enum:
          - queued
          - running
          - done
          - failed
          title: Status
          type: string
        topology:
          $ref: '#/components/schemas/Topology'
      required:
      - id
      - name
      - label
      - collection
      - sha256
      - format
      - size_bytes
      - created_at
      - status
      - topology
      - job_id
      title: MeshOut
      type: object
    NeighborOut:
      additionalProperties: false
      description: A mesh found near a query.
      properties:
        distance:
          description: Euclidean distance of the descriptor vectors.
          minimum: 0.0
          title: Distance
          type: number
        id:
          title: Id
          type: string
        label:
          anyOf:
          - type: string
          - type: 'null'
          title: Label
        name:
          anyOf:
          - type: string
          - type: 'null'
          title: Name
      required:
      - id
      - name
      - label
      - distance
      title: NeighborOut
      type: object
    NeighborsOut:
      additionalProperties: false
      description: Nearest meshes of a stored mesh in its collection, ascending distance, itself excluded.
      properties:
        collection:
          title: Collection
          type: string
        k:
          title: K
          type: integer
        kind:
          $ref: '#/components/schemas/DescriptorKind'
        mesh_id:
          title: Mesh Id
          type: string
        neighbors:
          items:
            $ref: '#/components/schemas/NeighborOut'
          title: Neighbors
          type: array
      required:
      - mesh_id
      - kind
      - k
      - collection
      - neighbors
      title: NeighborsOut
      type: object
    NodalComponentOut:
      additionalProperties: false
      description: A connected component that has homology generators.
      properties:
        area:
          title: Area
          type: number
        component:
          title: Component
          type: integer
        generators:
          description: Indices of its generators among the mesh's.
          items:
            type: integer
          title: Generators
          type: array
        n_vertices:
          title: N Vertices
          type: integer
        skipped:
          anyOf:
          - type: string
          - type: 'null'
          description: Why its cycles were not computed (too many generators), or null.
          title: Skipped
      required:
      - component
      - n_vertices
      - area
      - generators
      title: NodalComponentOut
      type: object
    NodalOut:
      additionalProperties: false
      description: 'Characteristic cycles: one per homology generator, computed on each connected component

        that has generators (largest first), shortest first within a component.'
      properties:
        components:
          items:
            $ref: '#/components/schemas/NodalComponentOut'
          title: Components
          type: array
        cycles:
          items:
            $ref: '#/components/schemas/CycleOut'
          title: Cycles
          type: array
        n_components:
          anyOf:
          - type: integer
          - type: 'null'
          title: N Components
        n_generators:
          title: N Generators
          type: integer
      required:
      - n_generators
      - cycles
      title: NodalOut
      type: object
    Problem:
      additionalProperties: false
      description: An error (RFC 9457 problem details) with a stable machine-readable ``code``.
      properties:
        code:
          description: 'Stable code clients branch on: unsupported_format, too_large, invalid_mesh, non_manifold,
            degenerate_faces, empty_mesh, not_found, not_ready, unauthorized, invalid_request, unsupported_media_type,
            method_not_allowed, bad_request, compute_failed, unknown_kind, dimension_mismatch, compute_timeout,
            busy, unavailable, too_many_uploads, too_many_renders, shutting_down, request_timeout, too_many_connections,
            internal_error (mesh loading may add more specific invalid-mesh codes).'
          title: Code
          type: string
        detail:
          description: Human-readable explanation with the offending value.
          title: Detail
          type: string
        errors:
          description: Invalid fields (invalid_request only).
          items:
            $ref: '#/components/schemas/ValidationIssue'
          title: Errors
          type: array
        instance:
          anyOf:
          - type: string
          - type: 'null'
          description: Request path that produced the error.
          title: Instance
        status:
          description: HTTP status code, repeated.
          title: Status
          type: integer
        title:
          description: HTTP status phrase.
          title: Title
          type: string
        type:
          default: about:blank
          description: Problem type URI; 'about:blank' for all.
          title: Type
          type: string
      required:
      - title
      - status
      - code
      - detail
      title: Problem
      type: object
    SearchOut:
      additionalProperties: false
      description: Nearest stored meshes of an uploaded query mesh (the query is not stored).
      properties:
        collection:
          title: Collection
          type: string
        config_hash:
          title: Config Hash
          type: string
        k:
          title: K
          type: integer
        kind:
          $ref: '#/components/schemas/DescriptorKind'
        neighbors:
          items:
            $ref: '#/components/schemas/NeighborOut'
          title: Neighbors
          type: array
        topology:
          $ref: '#/components/schemas/Topology'
      required:
      - kind
      - k
      - collection
      - config_hash
      - topology
      - neighbors
      title: SearchOut
      type: object
    SpectrumFamily:
      additionalProperties: true
      description: The rows of the phase grid where generator ``generator`` is swept, the others at 0.
      properties:
        betas:
          description: Phase of the swept generator at each row, radians.
          items:
            type: number
          title: Betas
          type: array
        generator:
          minimum: 0.0
          title: Generator
          type: integer
        rows:
          description: Row indices into 'phases' and 'eigenvalues'.
          items:
            type: integer
          title: Rows
          type: array
      required:
      - generator
      - rows
      - betas
      title: SpectrumFamily
      type: object
    SpectrumOut:
      additionalProperties: false
      description: Eigenvalues over the phase grid of a stored mesh.
      properties:
        eigenvalues:
          description: (S, k) eigenvalues per grid row.
          items:
            items:
              type: number
            type: array
          title: Eigenvalues
          type: array
        error_bounds:
          description: (S, k) certified relative error bound of each eigenvalue.
          items:
            items:
              type: number
            type: array
          title: Error Bounds
          type: array
        families:
          items:
            $ref: '#/components/schemas/SpectrumFamily'
          title: Families
          type: array
        max_error_bound:
          anyOf:
          - type: number
          - type: 'null'
          description: The largest of error_bounds (None for old records).
          title: Max Error Bound
        mesh_id:
          title: Mesh Id
          type: string
        phases:
          description: (S, G) phases per grid row, radians.
          items:
            items:
              type: number
            type: array
          title: Phases
          type: array
        solve_paths:
          description: 'Per grid row, how it was solved: ''reduced'' (certified in the reduced basis)
            or the eigensolver steps of its full solve, e.g. ''lanczos'' or ''lanczos>cold-start'' (''>kept'':
            pairs kept at their achieved residuals).'
          items:
            type: string
          title: Solve Paths
          type: array
      required:
      - mesh_id
      - phases
      - eigenvalues
      - families
      title: SpectrumOut
      type: object
    Topology:
      additionalProperties: false
      description: Topology and size of a validated surface mesh.
      properties:
        area:
          description: Surface area in squared mesh units.
          minimum: 0.0
          title: Area
          type: number
        euler_characteristic:
          title: Euler Characteristic
          type: integer
        genus:
          description: Sum of the genera of the connected components.
          minimum: 0.0
          title: Genus
          type: integer
        n_boundaries:
          description: Number of boundary loops.
          minimum: 0.0
          title: N Boundaries
          type: integer
        n_components:
          minimum: 0.0
          title: N Components
          type: integer
        n_faces:
          minimum: 0.0
          title: N Faces
          type: integer
        n_vertices:
          minimum: 0.0
          title: N Vertices
          type: integer
      required:
      - n_vertices
      - n_faces
      - genus
      - n_boundaries
      - n_components
      - euler_characteristic
      - area
      title: Topology
      type: object
    UploadOut:
      additionalProperties: false
      description: 'Answer to an upload: the mesh record and the job computing its descriptors.'
      properties:
        created:
          description: False when the same bytes were already stored in this collection.
          title: Created
          type: boolean
        job_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Job Id
        mesh:
          $ref: '#/components/schemas/MeshOut'
      required:
      - mesh
      - job_id
      - created
      title: UploadOut
      type: object
    ValidationIssue:
      additionalProperties: false
      description: One invalid field of a request.
      properties:
        loc:
          description: 'Where: e.g. [''query'', ''k''] or [''body'', ''file''].'
          items:
            anyOf:
            - type: string
            - type: integer
          title: Loc
          type: array
        msg:
          description: What is wrong with it.
          title: Msg
          type: string
        type:
          description: Machine-readable kind of the problem, e.g. 'greater_than'.
          title: Type
          type: string
      required:
      - loc
      - msg
      - type
      title: ValidationIssue
      type: object
    ZerosOut:
      additionalProperties: false
      description: Isolated zeros of a complex eigenfunction (paper §4.4).
      properties:
        eigenvalue:
          anyOf:
          - type: number
          - type: 'null'
          title: Eigenvalue
        faces:
          description: Face containing each zero.
          items:
            type: integer
          title: Faces
          type: array
        index:
          anyOf:
          - type: integer
          - type: 'null'
          description: Eigenfunction index (0-based).
          title: Index
        index_sum:
          description: 0 on a closed surface, the boundary winding otherwise.
          title: Index Sum
          type: integer
        indices:
          description: 'Index of each zero: +1 or -1.'
          items:
            type: integer
          title: Indices
          type: array
        n_zeros:
          title: N Zeros
          type: integer
        phases:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          description: Phase per generator (radians).
          title: Phases
        points:
          description: Position of each zero (mesh coordinates).
          items:
            items:
              type: number
            type: array
          title: Points
          type: array
      required:
      - points
      - faces
      - indices
      - index_sum
      - n_zeros
      title: ZerosOut
      type: object
  securitySchemes:
    HTTPBearer:
      description: Required on POST and DELETE when the server sets PHASEDNA_API_KEY.
      scheme: bearer
      type: http
info:
  description: 'Shape retrieval with spectra of complex line bundle Laplacians.


    Upload triangle meshes (OBJ, PLY, STL, OFF); each is validated on upload and its descriptors

    (Shape-DNA and heat-kernel signatures, ordinary and extended over a grid of phases) are computed

    by background workers. Query nearest neighbours of a stored mesh or of an uploaded query mesh.


    Errors are `application/problem+json` with a stable `code`. When the server sets

    `PHASEDNA_API_KEY`, POST and DELETE need `Authorization: Bearer <key>`.

    '
  title: phasedna
  version: 0.1.0
openapi: 3.1.0
paths:
  /:
    get:
      description: The single-page interface; it talks to this API with the same-origin ``/v1`` routes.
      operationId: getPage
      responses:
        '200':
          content:
            text/html:
              schema:
                type: string
          description: The page (HTML).
      summary: 'The web page: upload, browse, compare, see the eigenfunctions'
      tags:
      - page
  /healthz:
    get:
      description: '200 when the database answers a read and takes a write (``status`` ``"degraded"``
        when

        fewer workers than configured are alive); 503 ``unavailable`` when uploads cannot be stored.'
      operationId: healthz
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthOut'
          description: Successful Response
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
      summary: 'Can the service accept uploads: database reads and writes, workers, queue'
      tags:
      - system
  /v1/collections:
    get:
      description: Every collection with at least one mesh, by name, read from the collection counters.
      operationId: listCollections
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CollectionListOut'
          description: Successful Response
      summary: List the collections that hold meshes, with their counts
      tags:
      - collections
  /v1/collections/{name}/calibration:
    get:
      description: 'Per calibrated descriptor kind: the scale of each block (each block divided by its
        mean

        pairwise distance over the collection, floored), its version and whether it is frozen. A

        collection without a stored calibration (too few meshes, or none yet) shows the default:

        scale 1 everywhere, version 0.'
      operationId: getCalibration
      parameters:
      - description: Collection name (1-100 letters, digits, '.', '_' or '-', starting with a letter or
          digit).
        in: path
        name: name
        required: true
        schema:
          description: Collection name (1-100 letters, digits, '.', '_' or '-', starting with a letter
            or digit).
          pattern: ^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$
          title: Name
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CalibrationsOut'
          description: Successful Response
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
      summary: The calibrated metric of a collection
      tags:
      - collections
  /v1/config:
    get:
      description: Descriptor config (JSON), its version and hash, and the descriptor kinds it produces.
      operationId: getConfig
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ConfigOut'
          description: Successful Response
      summary: The descriptor configuration in use
      tags:
      - system
  /v1/jobs/{job_id}:
    get:
      description: queued | running | done | failed, with the error code and message when failed.
      operationId: getJob
      parameters:
      - description: Job id (32 hex digits); anything else is 404.
        in: path
        name: job_id
        required: true
        schema:
          description: Job id (32 hex digits); anything else is 404.
          title: Job Id
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobOut'
          description: Successful Response
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
      summary: State of a descriptor job
      tags:
      - jobs
  /v1/meshes:
    get:
      description: One page of meshes matching the filters, with the total count.
      operationId: listMeshes
      parameters:
      - description: Only this collection.
        in: query
        name: collection
        required: false
        schema:
          anyOf:
          - pattern: ^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$
            type: string
          - type: 'null'
          description: Only this collection.
          title: Collection
      - description: Only this label.
        in: query
        name: label
        required: false
        schema:
          anyOf:
          - maxLength: 255
            type: string
          - type: 'null'
          description: Only this label.
          title: Label
      - in: query
        name: offset
        required: false
        schema:
          default: 0
          maximum: 10000000
          minimum: 0
          title: Offset
          type: integer
      - in: query
        name: limit
        required: false
        schema:
          default: 50
          maximum: 500
          minimum: 1
          title: Limit
          type: integer
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MeshListOut'
          description: Successful Response
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
      summary: List stored meshes
      tags:
      - meshes
    post:
      description: 'Parse and validate the mesh, store its bytes and a queued job in one transaction.


        Answers 202 for a new mesh and 200 with the existing record when the same bytes are already

        in the collection. A mesh that is invalid as stored but has one sound repair (duplicate or

        degenerate faces, bow-tie vertices, ...) is repaired and the record lists its ``repairs``

        (``PHASEDNA_REPAIR=strict`` refuses it instead); other invalid meshes are refused here (422

        with the reason), and so are meshes the descriptor config cannot describe (too few free

        nodes); only the spectral computation is deferred. At most ``PHASEDNA_UPLOAD_SLOTS`` uploads are
        read and parsed at once (429 past

        the wait).'
      operationId: uploadMesh
      requestBody:
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_uploadMesh'
        required: true
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/UploadOut'
          description: The same bytes are already stored in this collection; no new job.
          links:
            DeleteMesh:
              operationId: deleteMesh
              parameters:
                mesh_id: $response.body#/mesh/id
            GetDescriptor:
              operationId: getDescriptor
              parameters:
                mesh_id: $response.body#/mesh/id
            GetJob:
              operationId: getJob
              parameters:
                job_id: $response.body#/job_id
            GetMesh:
              operationId: getMesh
              parameters:
                mesh_id: $response.body#/mesh/id
            GetNeighbors:
              operationId: getNeighbors
              parameters:
                mesh_id: $response.body#/mesh/id
        '202':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/UploadOut'
          description: Stored; the descriptor job is queued.
          links:
            DeleteMesh:
              operationId: deleteMesh
              parameters:
                mesh_id: $response.body#/mesh/id
            GetDescriptor:
              operationId: getDescriptor
              parameters:
                mesh_id: $response.body#/mesh/id
            GetJob:
              operationId: getJob
              parameters:
                job_id: $response.body#/job_id
            GetMesh:
              operationId: getMesh
              parameters:
                mesh_id: $response.body#/mesh/id
            GetNeighbors:
              operationId: getNeighbors
              parameters:
                mesh_id: $response.body#/mesh/id
        '400':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The request body could not be parsed (code bad_request).
        '401':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: API key missing or wrong (code unauthorized).
        '413':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Body or mesh above the limits (code too_large).
        '415':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not a supported mesh format (unsupported_format) or the body is not multipart/form-data
            (unsupported_media_type).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
      security:
      - {}
      - HTTPBearer: []
      summary: Upload a mesh and queue its descriptor computation
      tags:
      - meshes
  /v1/meshes/{mesh_id}:
    delete:
      description: Delete the mesh; its bytes go when no other mesh references them.
      operationId: deleteMesh
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      responses:
        '204':
          description: Successful Response
        '401':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: API key missing or wrong (code unauthorized).
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
      security:
      - {}
      - HTTPBearer: []
      summary: Delete a mesh with its descriptors, spectrum and job
      tags:
      - meshes
    get:
      description: Metadata, topology and computation status of one mesh.
      operationId: getMesh
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MeshOut'
          description: The mesh.
          links:
            DeleteMesh:
              operationId: deleteMesh
              parameters:
                mesh_id: $response.body#/id
            GetDescriptor:
              operationId: getDescriptor
              parameters:
                mesh_id: $response.body#/id
            GetMesh:
              operationId: getMesh
              parameters:
                mesh_id: $response.body#/id
            GetNeighbors:
              operationId: getNeighbors
              parameters:
                mesh_id: $response.body#/id
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
      summary: Read a mesh's metadata, topology and status
      tags:
      - meshes
  /v1/meshes/{mesh_id}/descriptor:
    get:
      description: The vector of ``kind`` under the current descriptor config, and that config's hash.
      operationId: getDescriptor
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      - description: Descriptor kind.
        in: query
        name: kind
        required: false
        schema:
          $ref: '#/components/schemas/DescriptorKind'
          default: blocks
          description: Descriptor kind.
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DescriptorOut'
          description: Successful Response
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '409':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The descriptors are not computed yet, or their computation failed (code not_ready).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
      summary: Read a stored descriptor vector
      tags:
      - meshes
  /v1/meshes/{mesh_id}/eigenfunctions/{index}:
    get:
      description: 'Eigenfunction ``index`` of the bundle Laplacian (P1, Neumann) with the given phases:

        real and imaginary parts, modulus and phase per vertex, isolated zeros with their indices,

        and the cuts (vertex paths) the phases jump across.'
      operationId: getEigenfunction
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      - description: Eigenfunction index, 0-based by ascending eigenvalue.
        in: path
        name: index
        required: true
        schema:
          description: Eigenfunction index, 0-based by ascending eigenvalue.
          maximum: 31
          minimum: 0
          title: Index
          type: integer
      - description: 'Phase (radians, |β| <= 2π) across each homology generator, shortest first; missing
          ones are 0. Repeat the parameter: phases=1.57&phases=0.'
        in: query
        name: phases
        required: false
        schema:
          default: []
          description: 'Phase (radians, |β| <= 2π) across each homology generator, shortest first; missing
            ones are 0. Repeat the parameter: phases=1.57&phases=0.'
          items:
            maximum: 6.283185307179586
            minimum: -6.283185307179586
            type: number
          maxItems: 16
          title: Phases
          type: array
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EigenfunctionOut'
          description: The eigenfunction.
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '500':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computing process crashed or was killed while computing (worker_crashed); a
            retry may succeed.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
        '507':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation ran out of memory (out_of_memory).
      summary: 'A complex eigenfunction at a phase vector: values per vertex, zeros, cuts'
      tags:
      - pictures
  /v1/meshes/{mesh_id}/eigenfunctions/{index}.png:
    get:
      description: 'Phase as a cyclic colour, modulus as contour lines, isolated zeros marked with their

        index (+1 red, -1 blue), the cuts dashed (PNG).'
      operationId: getEigenfunctionPlot
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      - description: Eigenfunction index, 0-based by ascending eigenvalue.
        in: path
        name: index
        required: true
        schema:
          description: Eigenfunction index, 0-based by ascending eigenvalue.
          maximum: 31
          minimum: 0
          title: Index
          type: integer
      - description: 'Phase (radians, |β| <= 2π) across each homology generator, shortest first; missing
          ones are 0. Repeat the parameter: phases=1.57&phases=0.'
        in: query
        name: phases
        required: false
        schema:
          default: []
          description: 'Phase (radians, |β| <= 2π) across each homology generator, shortest first; missing
            ones are 0. Repeat the parameter: phases=1.57&phases=0.'
          items:
            maximum: 6.283185307179586
            minimum: -6.283185307179586
            type: number
          maxItems: 16
          title: Phases
          type: array
      - description: Picture width in pixels.
        in: query
        name: size
        required: false
        schema:
          default: 640
          description: Picture width in pixels.
          maximum: 1600
          minimum: 64
          title: Size
          type: integer
      responses:
        '200':
          content:
            image/png:
              schema:
                format: binary
                type: string
          description: PNG image.
        '401':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: API key missing or wrong (code unauthorized).
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '500':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computing process crashed or was killed while computing (worker_crashed); a
            retry may succeed.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
        '507':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation ran out of memory (out_of_memory).
      summary: Picture of a complex eigenfunction at a phase vector
      tags:
      - pictures
  /v1/meshes/{mesh_id}/geometry:
    get:
      description: 'The validated mesh as flat arrays (x, y, z per vertex; three vertex indices per

        triangle); for a solid, its boundary surface.'
      operationId: getGeometry
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/GeometryOut'
          description: Flat vertex and face arrays.
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
      summary: Vertices and triangles of the mesh, for a 3D view
      tags:
      - pictures
  /v1/meshes/{mesh_id}/neighbors:
    get:
      description: 'The ``k`` nearest meshes of the collection by descriptor distance, ascending; the
        mesh

        itself is excluded.'
      operationId: getNeighbors
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      - description: Number of neighbours.
        in: query
        name: k
        required: false
        schema:
          default: 10
          description: Number of neighbours.
          maximum: 100
          minimum: 1
          title: K
          type: integer
      - description: Descriptor kind.
        in: query
        name: kind
        required: false
        schema:
          $ref: '#/components/schemas/DescriptorKind'
          default: blocks
          description: Descriptor kind.
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/NeighborsOut'
          description: Successful Response
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '409':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The descriptors are not computed yet, or their computation failed (code not_ready).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
      summary: Nearest meshes in the same collection
      tags:
      - meshes
  /v1/meshes/{mesh_id}/nodal:
    get:
      description: 'For each real bundle (phases 0 or π) the zero set of its first eigenfunction; one
        cycle

        per homology generator, shortest first, with its Z_2 class (paper §4.4–4.5).'
      operationId: getNodal
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/NodalOut'
          description: The characteristic cycles.
        '401':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: API key missing or wrong (code unauthorized).
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '500':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computing process crashed or was killed while computing (worker_crashed); a
            retry may succeed.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
        '507':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation ran out of memory (out_of_memory).
      summary: Zero sets of real eigenfunctions and the characteristic cycles they give
      tags:
      - pictures
  /v1/meshes/{mesh_id}/spectrum:
    get:
      description: Phases (S, G) and eigenvalues (S, k) of the grid, and the families of the plan.
      operationId: getSpectrum
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SpectrumOut'
          description: Successful Response
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '409':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The descriptors are not computed yet, or their computation failed (code not_ready).
      summary: Eigenvalues over the phase grid
      tags:
      - meshes
  /v1/meshes/{mesh_id}/spectrum.png:
    get:
      description: 'Eigenvalues against the phase of each swept generator (PNG). A sweep (``steps``) is
        a

        render: it waits for its slot without holding a request thread (see

        :mod:`service.api.pictures`).'
      operationId: getSpectrumPlot
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      - description: 'Phases per generator of a fine sweep computed on demand (cached); default: the stored
          grid.'
        in: query
        name: steps
        required: false
        schema:
          anyOf:
          - maximum: 65
            minimum: 3
            type: integer
          - type: 'null'
          description: 'Phases per generator of a fine sweep computed on demand (cached); default: the
            stored grid.'
          title: Steps
      - description: Eigenvalues per phase of the fine sweep.
        in: query
        name: k
        required: false
        schema:
          default: 8
          description: Eigenvalues per phase of the fine sweep.
          maximum: 24
          minimum: 1
          title: K
          type: integer
      responses:
        '200':
          content:
            image/png:
              schema:
                format: binary
                type: string
          description: PNG image.
        '401':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: API key missing or wrong (code unauthorized).
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '409':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The descriptors are not computed yet, or their computation failed (code not_ready).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
      summary: Plot of the eigenvalues against the phase, one panel per family
      tags:
      - meshes
  /v1/meshes/{mesh_id}/thumbnail.png:
    get:
      description: The mesh in grey, shaded by inclination to the viewer (PNG).
      operationId: getThumbnail
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      - description: Width and height in pixels.
        in: query
        name: size
        required: false
        schema:
          default: 160
          description: Width and height in pixels.
          maximum: 512
          minimum: 64
          title: Size
          type: integer
      responses:
        '200':
          content:
            image/png:
              schema:
                format: binary
                type: string
          description: PNG image.
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '500':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computing process crashed or was killed while computing (worker_crashed); a
            retry may succeed.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
        '507':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation ran out of memory (out_of_memory).
      summary: A small shaded picture of the mesh
      tags:
      - pictures
  /v1/meshes/{mesh_id}/zeros:
    get:
      description: 'Positions, faces and indices (+1 / -1) of the isolated zeros, and the index sum (0
        on a

        closed surface, the boundary winding otherwise).'
      operationId: getZeros
      parameters:
      - description: Mesh id (32 hex digits); anything else is 404.
        in: path
        name: mesh_id
        required: true
        schema:
          description: Mesh id (32 hex digits); anything else is 404.
          title: Mesh Id
          type: string
      - description: Eigenfunction index, 0-based.
        in: query
        name: index
        required: false
        schema:
          default: 0
          description: Eigenfunction index, 0-based.
          maximum: 31
          minimum: 0
          title: Index
          type: integer
      - description: 'Phase (radians, |β| <= 2π) across each homology generator, shortest first; missing
          ones are 0. Repeat the parameter: phases=1.57&phases=0.'
        in: query
        name: phases
        required: false
        schema:
          default: []
          description: 'Phase (radians, |β| <= 2π) across each homology generator, shortest first; missing
            ones are 0. Repeat the parameter: phases=1.57&phases=0.'
          items:
            maximum: 6.283185307179586
            minimum: -6.283185307179586
            type: number
          maxItems: 16
          title: Phases
          type: array
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ZerosOut'
          description: The zeros.
        '404':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: No such mesh or job; also for a malformed id (code not_found).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '500':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computing process crashed or was killed while computing (worker_crashed); a
            retry may succeed.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
        '507':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation ran out of memory (out_of_memory).
      summary: Isolated zeros of a complex eigenfunction and their indices
      tags:
      - pictures
  /v1/search:
    post:
      description: Compute the query's descriptor (bounded in size and time) and rank the collection.
      operationId: searchByMesh
      requestBody:
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_searchByMesh'
        required: true
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SearchOut'
          description: Successful Response
        '400':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The request body could not be parsed (code bad_request).
        '401':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: API key missing or wrong (code unauthorized).
        '413':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Body or mesh above the limits (code too_large).
        '415':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not a supported mesh format (unsupported_format) or the body is not multipart/form-data
            (unsupported_media_type).
        '422':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Invalid parameters (invalid_request) or a mesh that is not a valid surface (invalid_mesh,
            non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor cannot be computed (compute_failed,
            too_few_nodes, bad_line_structure).
        '429':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds
            of the Retry-After header.
        '500':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computing process crashed or was killed while computing (worker_crashed); a
            retry may succeed.
        '503':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Every query computation slot is busy (busy) or the database is unreachable or cannot
            be written (unavailable); retry later.
        '504':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation took longer than its time limit and was stopped (compute_timeout).
        '507':
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: The computation ran out of memory (out_of_memory).
      security:
      - {}
      - HTTPBearer: []
      summary: Nearest stored meshes of an uploaded query mesh (not stored)
      tags:
      - search
tags:
- description: Upload, list, read and delete meshes; descriptors, spectra and neighbours of a stored mesh.
  name: meshes
- description: Background descriptor computations.
  name: jobs
- description: Search by an uploaded query mesh.
  name: search
- description: Eigenfunctions, zeros, characteristic cycles, spectral flow and thumbnails of a stored
    mesh.
  name: pictures
- description: The collections that hold meshes and the calibrated metric of each.
  name: collections
- description: Health and configuration.
  name: system
- description: The web page for people.
  name: page
