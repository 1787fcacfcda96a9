"""CurveZMQ: a client with the edge's public key gets through; one without does not."""

import stat

import pytest
import zmq

from conductor.service.curve import secure_client, secure_server, write_server_keys
from conductor.service.keys import KeyFileError
from conductor.service.launcher import free_port


def test_only_clients_that_know_the_edge_public_key_get_through(tmp_path):
    secret, public = write_server_keys(tmp_path)
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600 and "secret" not in public.read_text()
    other = tmp_path / "other"
    write_server_keys(other)  # another edge's keys: the wrong public key
    ctx = zmq.Context.instance()
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    pull = ctx.socket(zmq.PULL)
    pull.setsockopt(zmq.LINGER, 0)
    secure_server(pull, tmp_path)
    pull.bind(endpoint)
    socks = []
    for folder, payload in ((other, b"wrong key"), (None, b"plain"), (tmp_path, b"right key")):
        push = ctx.socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 0)
        if folder is not None:
            secure_client(push, folder)
        push.connect(endpoint)
        socks.append((push, payload))
    for push, payload in socks:
        try:
            push.send(payload, zmq.NOBLOCK)
        except zmq.Again:
            pass
    got = []
    while pull.poll(1500):
        got.append(pull.recv())
    for push, _ in socks:
        push.close(0)
    pull.close(0)
    assert got == [b"right key"]


def test_curve_key_files_are_never_silently_replaced_and_must_parse(tmp_path):
    write_server_keys(tmp_path)
    with pytest.raises(KeyFileError, match="exists"):
        write_server_keys(tmp_path)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "edge.curve.pub").write_text('{"public": "short"}')
    sock = zmq.Context.instance().socket(zmq.PUSH)
    with pytest.raises(KeyFileError, match="40 Z85"):
        secure_client(sock, tmp_path / "bad")
    sock.close(0)
