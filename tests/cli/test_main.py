import subprocess
import sys
import time

from click.testing import CliRunner

from facetrack_cli import __version__
from facetrack_cli.cli.main import cli


def test_version() -> None:
    result = CliRunner().invoke(cli, ["--version"])
    assert result.exit_code == 0
    assert __version__ in result.output


def test_help_is_fast_and_imports_no_heavy_library() -> None:
    code = (
        "import sys, time; t = time.perf_counter();"
        "from facetrack_cli.cli.main import cli;"
        "from click.testing import CliRunner;"
        "r = CliRunner().invoke(cli, ['--help']); assert r.exit_code == 0, r.output;"
        "heavy = {'torch', 'cv2', 'scipy', 'kornia', 'pandas', 'matplotlib'} & set(sys.modules);"
        "print(sorted(heavy))"
    )
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    # generous bound: the point is that no heavy library is imported (checked above)
    assert time.perf_counter() - start < 5.0
