"""An S3-compatible server on loopback (moto's), for the object-store tests.

``s3_store`` starts one per test session (in its own process), points fsspec at it for this
process and, through ``FSSPEC_S3``, for every process started after it
(Dask workers), and yields a function that makes an empty bucket.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import uuid

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def s3_store():
    pytest.importorskip("moto.server")
    pytest.importorskip("s3fs")
    import fsspec

    # its own process: in this one it would compete with the pipeline for the GIL
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1",
                               "-p", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if server.poll() is not None or time.time() > deadline:
                raise RuntimeError("the S3 test server (moto) did not start")
            time.sleep(0.1)
    conf = {"key": "testing", "secret": "testing",
            "client_kwargs": {"endpoint_url": f"http://127.0.0.1:{port}",
                              "region_name": "us-east-1"}}
    saved_env, saved_conf = os.environ.get("FSSPEC_S3"), fsspec.config.conf.get("s3")
    os.environ["FSSPEC_S3"] = json.dumps(conf)
    fsspec.config.conf["s3"] = conf
    fs = fsspec.filesystem("s3", skip_instance_cache=True, **conf)

    def bucket() -> str:
        name = f"b-{uuid.uuid4().hex[:12]}"
        fs.call_s3("create_bucket", Bucket=name)
        return f"s3://{name}"

    try:
        yield bucket
    finally:
        server.terminate()
        server.wait(30)
        if saved_env is None:
            os.environ.pop("FSSPEC_S3", None)
        else:
            os.environ["FSSPEC_S3"] = saved_env
        if saved_conf is None:
            fsspec.config.conf.pop("s3", None)
        else:
            fsspec.config.conf["s3"] = saved_conf
