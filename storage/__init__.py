"""Where bytes live: scan folders of PNG/TIFF frames and Zarr scan archives.

``open_scans`` gives one reader interface over both sources; ``archive.ingest``
turns scan folders into an archive. Every error names the scan, the frame and
the file.
"""
