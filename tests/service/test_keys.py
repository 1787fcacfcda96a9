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
    assert ring.of(1000) == keys[1] and ring.by_key_id(keys[2].key_id) == keys[2]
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


@pytest.mark.parametrize(
    "content",
    [
        "not json",
        json.dumps({"agent_id": 1}),
        json.dumps({"agent_id": 1, "key": "zz" * 32}),
        json.dumps({"agent_id": 1, "key": "ab" * 16}),  # 16 bytes, not 32
        json.dumps({"agent_id": True, "key": "ab" * 32}),
        json.dumps({"agent_id": -1, "key": "ab" * 32}),
        json.dumps({"agent_id": 1, "key": "ab" * 32, "pad": "x" * 5000}),  # oversized
    ],
)
def test_malformed_key_files_fail_with_the_file_named(tmp_path, content):
    path = tmp_path / "agent-1.key"
    path.write_text(content)
    with pytest.raises(KeyFileError, match="agent-1.key"):
        load_key(path)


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
