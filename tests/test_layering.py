"""The layering runs one way (docs/layout.md): hjepa_core imports no web/DB/Ray code, workers never service;
in service, SQL stays in its query modules."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "hjepa_core": {"service", "workers", "fastapi", "sqlalchemy", "ray", "mlflow", "uvicorn", "alembic", "starlette"},
    "workers": {"service", "fastapi", "uvicorn", "starlette"},
}


def imported_roots(path: pathlib.Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_respect_layering(package):
    offenders = {
        str(f.relative_to(ROOT)): sorted(imported_roots(f) & FORBIDDEN[package])
        for f in (ROOT / package).rglob("*.py")
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert offenders == {}, f"{package} breaks the one-way layering: {offenders}"


def test_layering_check_detects_a_violation(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import ray\nfrom service.api import app\n")
    assert imported_roots(bad) >= {"ray", "service"}


# Routes and commands call the query modules (service.reads, service.auth, service.sweep_progress, ...):
# none of them builds SQL of its own, so the queries can be read, tuned and tested in one layer.
SQL_FREE = ("service/api/routes", "service/cli")


@pytest.mark.parametrize("package", SQL_FREE)
def test_routes_and_commands_import_no_sqlalchemy(package):
    files = sorted((ROOT / package).rglob("*.py"))
    offenders = [str(f.relative_to(ROOT)) for f in files if "sqlalchemy" in imported_roots(f)]
    assert files and offenders == [], f"{package} runs SQL of its own in {offenders}"


def test_the_sqlalchemy_check_sees_an_import_inside_a_function(tmp_path):
    lazy = tmp_path / "lazy.py"
    lazy.write_text("def count(session):\n    import sqlalchemy as sa\n    return session.scalar(sa.select(1))\n")
    assert "sqlalchemy" in imported_roots(lazy)


def imported_modules(path: pathlib.Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return found


def is_cli(module: str) -> bool:
    return module == "service.cli" or module.startswith("service.cli.")


# `hjepa bench` runs the benchmarks; they import no command, so the packages form no cycle.
def test_benchmarks_import_no_cli_module():
    offenders = {str(f.relative_to(ROOT)): sorted(m for m in imported_modules(f) if is_cli(m))
                 for f in sorted((ROOT / "benchmarks").rglob("*.py"))}
    assert {k: v for k, v in offenders.items() if v} == {}


# The scheduler's side of the job system (and the fit worker's) drives the queues and the run records
# through their methods: it builds no SQL and touches no table (procrastinate's split: the worker
# loop never runs SQL).
JOB_LOOP = ("service/jobs/scheduler.py", "service/jobs/run_tracking.py", "service/jobs/fit_worker.py")
SQL_MODULES = {"sqlalchemy", "service.tables", "service.jobs.queue_sql", "service.jobs.graph"}


def sql_imports(path: pathlib.Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        found |= {name for name in names if any(name == m or name.startswith(m + ".") for m in SQL_MODULES)}
    return found


@pytest.mark.parametrize("module", JOB_LOOP)
def test_the_scheduler_runs_no_sql_of_its_own(module):
    assert sql_imports(ROOT / module) == set(), f"{module} reaches into the tables"


def test_the_sql_check_detects_a_table_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import sqlalchemy as sa\nfrom service.tables import Job\nfrom service import queue\n")
    assert sql_imports(bad) == {"sqlalchemy", "service.tables", "service.tables.Job"}


def test_the_cli_check_tells_the_cli_from_the_client(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from service.cli.demo import runs_live\nfrom service.client import Client\n")
    assert sorted(m for m in imported_modules(bad) if is_cli(m)) == ["service.cli.demo", "service.cli.demo.runs_live"]
