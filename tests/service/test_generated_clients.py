"""Clients generated from /openapi.json drive a live server: Python (openapi-python-client)
and TypeScript (openapi-typescript types, openapi-fetch calls, checked by tsc, run by node).

Each one plans, reads the plan back, downloads the log (whole and one range) and the
figure, and gets a typed 422 whose code is the ``ErrorCode`` enum; the generated names
are the hand-written ones (``api/plans/create_plan.py``, ``operations["create_plan"]``).
The TypeScript half needs node and npm (``npm ci`` in tests/clients/ts is run here when
its node_modules is missing) and is skipped, saying so, without them.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from service.contract import ErrorCode

REPO = Path(__file__).parents[2]
CLIENTS = REPO / "tests" / "clients"
TS = CLIENTS / "ts"
PYTHON_CONFIG = CLIENTS / "openapi-python-client.yaml"
PACKAGE = "holoplan_generated_client"
CHAINED = {
    "system": "chained_form",
    "start": [0, 0, 0],
    "goal": [1, 1, 1],
    "duration": 4.0,
    "sample_rate": 10.0,
}
MCAP_MAGIC = b"\x89MCAP0\r\n"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def spec_file(live_server: str, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "openapi.json"
    with urllib.request.urlopen(f"{live_server}/openapi.json", timeout=30) as answer:
        path.write_bytes(answer.read())
    return path


def _run(args: list[str], cwd: Path, timeout: float = 120) -> str:
    env = os.environ | {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(
        args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    assert done.returncode == 0, f"{' '.join(args)}:\n{done.stdout}\n{done.stderr}"
    return done.stdout


# -- Python -------------------------------------------------------------------------------


GENERATOR = "openapi-python-client==0.29.1"
"""The Python generator, pinned. It requires httpx < 0.29, so it lives in its own venv
(tests/clients/python-tool, made here on first use from PyPI) rather than in the test
environment, whose httpx it would downgrade."""


def _generator() -> str:
    """The ``openapi-python-client`` executable: the test environment's if it has one,
    else the tool venv's (created and installed once)."""
    found = shutil.which("openapi-python-client", path=str(Path(sys.executable).parent))
    if found:
        return found
    tool = CLIENTS / "python-tool"
    executable = tool / "bin" / "openapi-python-client"
    if not executable.exists():
        _run([sys.executable, "-m", "venv", str(tool)], cwd=CLIENTS, timeout=120)
        _run([str(tool / "bin" / "pip"), "install", "-q", GENERATOR], cwd=CLIENTS, timeout=600)
    return str(executable)


@pytest.fixture(scope="module")
def python_client(spec_file: Path) -> Iterator[Path]:
    """The generated package, importable as :data:`PACKAGE`."""
    generator = _generator()
    root = spec_file.parent / "python"
    root.mkdir()
    out = root / PACKAGE
    _run(
        [
            generator,
            "generate",
            "--path",
            str(spec_file),
            "--output-path",
            str(out),
            "--meta",
            "none",
            "--config",
            str(PYTHON_CONFIG),
        ],
        cwd=root,
    )
    sys.path.insert(0, str(root))
    try:
        yield out
    finally:
        sys.path.remove(str(root))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(f"{PACKAGE}.")]:
            del sys.modules[name]


def test_python_client_names(python_client: Path) -> None:
    modules = sorted(
        str(p.relative_to(python_client)) for p in (python_client / "api").rglob("[!_]*.py")
    )
    assert modules == [
        "api/artefacts/get_plan_figure.py",
        "api/artefacts/get_plan_log.py",
        "api/exports/get_plan_mjcf.py",
        "api/exports/get_plan_trajectory.py",
        "api/exports/get_plan_urdf.py",
        "api/health/get_health.py",
        "api/plans/create_plan.py",
        "api/plans/get_plan.py",
    ]
    models = importlib.import_module(f"{PACKAGE}.models")
    assert sorted(c.value for c in models.ErrorCode) == sorted(c.value for c in ErrorCode)
    assert [f.value for f in models.FigureFormat] == ["png", "svg"]
    assert not [n for n in dir(models) if "PlansPlanId" in n or n.endswith(("Get", "Post"))]
    placed = [p.name for p in (python_client / "models").glob("*.py") if "type_" in p.name]
    assert not placed, placed  # an enum named after its place, e.g. holonomy_sign_type_0.py
    assert {s.value for s in models.HolonomySign} == {"upper", "lower"}
    assert models.Holonomy.__annotations__["form"] == "HolonomyForm | None | Unset"


def test_python_client_drives_the_server(python_client: Path, live_server: str) -> None:
    package = importlib.import_module(PACKAGE)
    types = importlib.import_module(f"{PACKAGE}.types")
    models = importlib.import_module(f"{PACKAGE}.models")
    create_plan = importlib.import_module(f"{PACKAGE}.api.plans.create_plan")
    get_plan = importlib.import_module(f"{PACKAGE}.api.plans.get_plan")
    get_plan_log = importlib.import_module(f"{PACKAGE}.api.artefacts.get_plan_log")
    get_plan_figure = importlib.import_module(f"{PACKAGE}.api.artefacts.get_plan_figure")
    get_health = importlib.import_module(f"{PACKAGE}.api.health.get_health")
    get_plan_trajectory = importlib.import_module(f"{PACKAGE}.api.exports.get_plan_trajectory")
    get_plan_urdf = importlib.import_module(f"{PACKAGE}.api.exports.get_plan_urdf")

    with package.Client(base_url=live_server, timeout=60.0) as client:
        plan = create_plan.sync(client=client, body=models.ChainedFormRequest.from_dict(CHAINED))
        assert isinstance(plan, models.ChainedPlanResponse), plan
        assert plan.validation.passed and len(plan.trajectory.t) == 41

        stored = get_plan.sync(plan_id=plan.id, client=client)
        assert isinstance(stored, models.ChainedPlanResponse)
        assert stored.to_dict() == plan.to_dict()

        log = get_plan_log.sync_detailed(plan_id=plan.id, client=client)
        assert log.status_code == 200 and isinstance(log.parsed, types.File)
        data = log.parsed.payload.read()
        assert data.startswith(MCAP_MAGIC) and data.endswith(MCAP_MAGIC)
        part = get_plan_log.sync_detailed(plan_id=plan.id, client=client, range_="bytes=0-7")
        assert part.status_code == 206 and part.parsed.payload.read() == MCAP_MAGIC

        png = get_plan_figure.sync(plan_id=plan.id, fmt=models.FigureFormat.PNG, client=client)
        assert isinstance(png, types.File)
        assert png.payload.read().startswith(PNG_MAGIC)

        table = get_plan_trajectory.sync(plan_id=plan.id, client=client)
        assert isinstance(table, types.File)
        assert table.payload.read().startswith(b"t_s,xi1,xi2,xi3,")
        no_arm = get_plan_urdf.sync(plan_id=plan.id, client=client)  # a chained plan
        assert isinstance(no_arm, models.ErrorResponse)
        assert no_arm.code is models.ErrorCode.NOT_AN_ARM_PLAN

        refused = create_plan.sync_detailed(
            client=client,
            body=models.ChainedFormRequest.from_dict(
                {k: v for k, v in CHAINED.items() if k != "duration"}
            ),
        )
        assert refused.status_code == 422
        assert isinstance(refused.parsed, models.ErrorResponse)
        assert refused.parsed.code is models.ErrorCode.DURATION_REQUIRED
        assert refused.parsed.argument == "duration"

        missing = get_plan.sync(plan_id="0" * 64, client=client)
        assert isinstance(missing, models.ErrorResponse)
        assert missing.code is models.ErrorCode.PLAN_NOT_FOUND

        alive = get_health.sync(client=client)
        assert isinstance(alive, models.Health) and alive.status == "ok"


def test_the_readmes_generated_client_example_runs(python_client: Path, live_server: str) -> None:
    """The README's example, run as written on the package generated here."""
    readme = (REPO / "README.md").read_text()
    blocks = [b.split("```")[0] for b in readme.split("```python\n")[1:]]
    (source,) = [b for b in blocks if "holoplan_client" in b]
    source = source.replace("holoplan_client", PACKAGE)
    source = source.replace("http://127.0.0.1:8000", live_server)
    scope: dict[str, Any] = {}
    exec(compile(source, "README.md", "exec"), scope)
    assert scope["plan"].validation.passed
    assert scope["log"].startswith(MCAP_MAGIC) and scope["log"].endswith(MCAP_MAGIC)


# -- TypeScript ---------------------------------------------------------------------------


def _npm() -> tuple[str, str]:
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node and npm are needed for the TypeScript client (apt: nodejs npm)")
    return node, npm


@pytest.fixture(scope="module")
def ts_build(spec_file: Path) -> Path:
    """A directory with the generated types, the checked and compiled program."""
    _, npm = _npm()
    if not (TS / "node_modules" / ".package-lock.json").exists():
        _run([npm, "ci", "--no-audit", "--no-fund"], cwd=TS, timeout=300)
    work = spec_file.parent / "ts"
    work.mkdir()
    for name in ("package.json", "tsconfig.json", "client.ts"):
        shutil.copy(TS / name, work / name)
    (work / "node_modules").symlink_to(TS / "node_modules", target_is_directory=True)
    bin_dir = TS / "node_modules" / ".bin"
    # a field with a default is optional in a request: not required in the types
    generate = [str(bin_dir / "openapi-typescript"), str(spec_file), "-o", "schema.d.ts"]
    _run([*generate, "--default-non-nullable", "false"], cwd=work)
    _run([str(bin_dir / "tsc"), "--noEmit", "-p", "."], cwd=work)
    _run([str(bin_dir / "tsc"), "-p", "."], cwd=work)
    return work


def test_typescript_client_names(ts_build: Path) -> None:
    types = (ts_build / "schema.d.ts").read_text()
    assert 'post: operations["create_plan"];' in types
    for operation in (
        "create_plan",
        "get_plan",
        "get_plan_log",
        "get_plan_figure",
        "get_plan_urdf",
        "get_plan_mjcf",
        "get_plan_trajectory",
        "get_health",
    ):
        assert f"    {operation}: {{" in types, operation
    assert 'fmt: components["schemas"]["FigureFormat"];' in types
    assert '"image/png": string;' in types and '"application/x-mcap": string;' in types
    assert "ErrorCode: " + " | ".join(f'"{c.value}"' for c in ErrorCode) + ";" in types


def test_typescript_client_drives_the_server(ts_build: Path, live_server: str) -> None:
    node, _ = _npm()
    got: dict[str, Any] = json.loads(
        _run([node, str(ts_build / "build" / "client.js"), live_server], cwd=ts_build)
    )
    assert got["checks"] == [True, True, True, True]
    assert len(got["id"]) == 64 and got["stored_id"] == got["id"] and got["samples"] == 41
    assert got["log"]["status"] == 200 and bytes(got["log"]["head"]) == MCAP_MAGIC
    assert got["log"]["size"] > 1000
    assert got["part"] == {"status": 206, "size": 8}
    assert got["figure"]["status"] == 200 and got["figure"]["type"] == "image/png"
    assert bytes(got["figure"]["head"]) == PNG_MAGIC
    assert got["refused"] == {"status": 422, "code": "duration_required", "argument": "duration"}
    assert got["health"] == "ok"
    assert got["trajectory"]["status"] == 200
    assert got["trajectory"]["header"].startswith("t_s,xi1,xi2,xi3,xi1_dot_per_s,")
    assert got["no_arm"] == {"status": 404, "code": "not_an_arm_plan"}
