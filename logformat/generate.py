"""Regenerate ridelog_pb2.py from ridelog.proto with grpcio-tools' bundled protoc (pinned).

    python -m logformat.generate

The generated file is committed so that users need no protoc; tests/test_logformat.py checks that
it is up to date with the .proto.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def generate(out_dir: Path) -> Path:
    """Run protoc on ridelog.proto into out_dir; return the generated module's path."""
    from grpc_tools import protoc

    status = protoc.main(["protoc", f"-I{HERE}", f"--python_out={out_dir}", str(HERE / "ridelog.proto")])
    if status != 0:
        raise RuntimeError(f"protoc failed with status {status}")
    return out_dir / "ridelog_pb2.py"


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        generated = generate(Path(tmp))
        (HERE / "ridelog_pb2.py").write_bytes(generated.read_bytes())
    print(f"wrote {HERE / 'ridelog_pb2.py'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
