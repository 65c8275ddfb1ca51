"""A file's digest read in chunks equals the digest of its bytes at once, across chunk boundaries."""
import hashlib

import pytest

from mvsmamba.utils.digest import file_sha256


@pytest.mark.parametrize("size", [0, 1, 4095, 4096, 4097, 3 * 4096 + 17])
def test_chunked_digest_equals_the_whole_files(tmp_path, size):
    data = bytes(range(256)) * (size // 256 + 1)
    path = tmp_path / "file.bin"
    path.write_bytes(data[:size])
    assert file_sha256(path, chunk_bytes=4096) == hashlib.sha256(data[:size]).hexdigest()
    path.write_bytes(data[:size] + b"x")  # one byte more is another file
    assert file_sha256(path, chunk_bytes=4096) != hashlib.sha256(data[:size]).hexdigest()
