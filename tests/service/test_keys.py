"""Key files: generated 0600, never silently replaced, strictly parsed; the keyring."""

import json
import stat

import pytest

from conductor.service.keys import (
    AgentKey,
    KeyFileError,
    Keyring,
    generate,
    key_path,
    load_key,
    load_public,
    public_path,
    write_key,
)


def test_generated_keys_load_back_private_and_distinct(tmp_path):
    paths = generate(tmp_path, [0, 1000, 1001])
    keys = [load_key(p) for p in paths]
    assert [k.agent_id for k in keys] == [0, 1000, 1001]
    assert len({k.secret for k in keys}) == 3 and len({k.key_id for k in keys}) == 3
    for p in paths:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    ring = Keyring.from_folder(tmp_path)
    assert len(ring) == 3
    assert ring.of(1000) == keys[1].verifier()
    assert ring.by_key_id(keys[2].key_id) == keys[2].verifier()
    assert ring.of(5) is None and ring.by_key_id(b"\0" * 8) is None


def test_an_existing_key_is_not_replaced_unless_asked(tmp_path):
    first = AgentKey.generate(7)
    write_key(tmp_path, first)
    with pytest.raises(KeyFileError, match="exists"):
        write_key(tmp_path, AgentKey.generate(7))
    assert load_key(key_path(tmp_path, 7)) == first
    second = AgentKey.generate(7)
    write_key(tmp_path, second, overwrite=True)
    assert load_key(key_path(tmp_path, 7)) == second


_BAD_KEY_FILES = [
    "not json",
    json.dumps({"agent_id": 1}),
    json.dumps({"agent_id": 1, "key": "zz" * 32}),
    json.dumps({"agent_id": 1, "key": "ab" * 16}),  # 16 bytes, not 32
    json.dumps({"agent_id": True, "key": "ab" * 32}),
    json.dumps({"agent_id": -1, "key": "ab" * 32}),
    json.dumps({"agent_id": 1, "key": "ab" * 32, "pad": "x" * 5000}),  # oversized
    json.dumps({"agent_id": 1, "scheme": "none", "key": "ab" * 32}),
]
_BAD_PUBLIC_FILES = [
    json.dumps({"agent_id": 1, "scheme": "ed25519"}),
    json.dumps({"agent_id": 1, "scheme": "hmac-sha256", "public": "ab" * 32}),
    json.dumps({"agent_id": 1, "scheme": "ed25519", "public": "ab" * 31}),
    json.dumps({"agent_id": 1, "scheme": "rot13", "public": "ab" * 32}),
    json.dumps([1, 2]),
]


@pytest.mark.parametrize(
    "name,content",
    [("agent-1.key", c) for c in _BAD_KEY_FILES] + [("agent-1.pub", c) for c in _BAD_PUBLIC_FILES],
)
def test_malformed_key_files_fail_with_the_file_named(tmp_path, name, content):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(KeyFileError, match=name):
        (load_public if name.endswith(".pub") else load_key)(path)


def test_a_keyring_refuses_two_keys_for_one_agent_and_empty_folders(tmp_path):
    a = AgentKey.generate(3)
    with pytest.raises(KeyFileError, match="two keys"):
        Keyring((a, AgentKey.generate(3)))
    with pytest.raises(KeyFileError, match="no agent"):
        Keyring.from_folder(tmp_path)
    with pytest.raises(KeyFileError, match="does not exist"):
        Keyring.from_folder(tmp_path / "missing")
    with pytest.raises(KeyFileError, match="repeat"):
        generate(tmp_path, [1, 1])


def test_ed25519_keys_leave_the_edge_only_public_keys(tmp_path):
    paths = generate(tmp_path, [0, 1000], scheme="ed25519")
    for agent, p in zip((0, 1000), paths, strict=True):
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
        assert stat.S_IMODE(public_path(tmp_path, agent).stat().st_mode) == 0o644
    own = load_key(paths[1])
    assert own.scheme == "ed25519" and own.tag_bytes == 64
    # The edge's folder needs the .pub files only: without the private files it loads
    # the same keyring, and what it holds cannot sign.
    for p in paths:
        p.unlink()
    ring = Keyring.from_folder(tmp_path)
    held = ring.of(1000)
    assert held == own.verifier() and held.material != own.secret
    data = b"header and body"
    assert held.verify(data, own.sign(data))
    assert not held.verify(data + b"!", own.sign(data))
    assert not ring.of(0).verify(data, own.sign(data))  # another agent's key
    assert not held.verify(data, own.sign(data)[:32])  # a tag of the wrong length


def test_a_folder_with_both_files_of_an_ed25519_agent_loads_it_once(tmp_path):
    generate(tmp_path, [5], scheme="ed25519")
    generate(tmp_path, [6])  # an HMAC agent beside it
    ring = Keyring.from_folder(tmp_path)
    assert len(ring) == 2 and ring.of(5).scheme == "ed25519" and ring.of(6).scheme == "hmac-sha256"
    with pytest.raises(KeyFileError, match="exists"):
        generate(tmp_path, [5], scheme="ed25519")
