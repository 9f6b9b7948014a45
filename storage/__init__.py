"""Where bytes live: the only package that reads or writes them.

Scan folders of PNG/TIFF frames and Zarr scan archives (``scans``: its
modules ``check``, ``folder``, ``archive``, ``open`` and ``ingest``; frame
files through ``images``), profile stores (``profiles``, ``chunks``), goldens
(``golden``), Parquet tables (``tables``), defect maps, reports, models and
board images. Every error names the scan, the frame and the file.

Where
    ``--results`` and a scan archive may be a local folder, a shared mount or
    any fsspec URL (``s3://bucket/prefix``, ``memory://...``); scan folders,
    the rig's own output, are read from disk. Every module reaches its bytes
    through one :class:`storage.fs.Root`, so the same code runs on all of
    them. Endpoint and credentials come from fsspec's configuration (``AWS_*``
    variables, or ``FSSPEC_S3='{"client_kwargs": {"endpoint_url": ...}}'``),
    which Dask workers inherit from the environment.

Commits
    Every result appears whole. A file is written to a temporary name and
    renamed (one PUT on an object store). A folder (profile store, golden,
    archive scan) is built under a hidden ``.staging-`` name (an archive's
    scans under ``ARCHIVE/.staging/``) and swapped in;
    on an object store a Zarr store is committed by deleting the old store's
    root ``zarr.json`` (it then reads as absent), copying the staged objects
    over, deleting stale ones and copying the staged root ``zarr.json``, which
    says ``complete``, last. A table partition's lock is
    ``RESULTS/locks/tables/<table>/detector=<key>/lot_id=<lot>/.lock``,
    outside the datasets: ``flock`` locally, and an object created with
    ``If-None-Match`` on an object store (broken after ``storage.fs.LEASE_S``,
    10 minutes: its run died). Readers ignore anything without ``complete``.

Scan archive (``scans.archive``, ``scans.ingest``)
    ``ARCHIVE/`` is a Zarr v3 group; each scan at ``ARCHIVE/<lot_id>/<part_id>``
    holds ``left`` and ``right`` arrays (frames, H, W), one chunk per frame and
    camera, the manifest (calibration inline) and a checksum per frame in its
    attributes, and ``complete: true`` written last. Ingest resumes: a
    complete scan with the same checksums is skipped.

Profile stores (``profiles``, ``chunks``)
    ``RESULTS/profiles/<detector>/<lot>/<part>.zarr``: ``xyz`` (frames, rows,
    3) float32 in the turntable frame (vibration corrected), NaN where a row
    has no point; ``flags`` (frames, rows) uint16; ``u_rect`` (frames, rows,
    2), the line's rectified columns in both images; ``frame_info`` (frames,
    fields named in its ``frame_info_fields`` attribute: the laser plane, the
    vibration reference and the input frames' checksums); ``edge_rows``
    (frames, rows), how far the surface goes on past a point that ends a run
    before a hole, in rectified rows; ``vibration_mm`` (frames, 3). Attributes:
    detector key and parameters, code version, source, manifest and input
    hashes, frame angles, ``complete``. Frame tasks read and write whole chunk
    objects with the arrays' own codecs; Zarr reads them as any other.

Tables (``tables``)
    ``RESULTS/tables/{parts,defects,holes,lots}/detector=<key>/lot_id=<lot>/``,
    upserted per part under the partition's lock (in ``RESULTS/locks/``) and
    not rewritten when unchanged. A part's rows are written defects, holes, then parts: the
    parts row is the commit, and ``read_committed`` keeps only defect and
    hole rows whose ``run_key`` matches their part's parts row.
"""
