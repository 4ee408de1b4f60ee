"""compose.yaml (the team deployment) and scripts/topology.sh (the same topology, natively, for the
integration tests) must describe the same services, commands, environment and ports."""

import copy
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "topology.sh"
# The script's ports are overridable through TOPOLOGY_*_PORT; compare against its defaults.
CLEAN_ENV = {"PATH": "/usr/bin:/bin", "HOME": "/tmp"}
INTERNAL = ("postgres", "ray-head", "ray-worker")  # reached only inside the deployment's network


def script(*args: str) -> list[list[str]]:
    out = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, check=True, env=CLEAN_ENV)
    return [line.split("\t") for line in out.stdout.splitlines()]


@pytest.fixture(scope="module")
def topology():
    return {
        "commands": {name: cmd for name, *cmd in script("commands", "compose")},
        "environment": {name: dict(a.split("=", 1) for a in env) for name, *env in script("environment", "compose")},
        "ports": dict(row[0].split("=") for row in script("ports")),
    }


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((ROOT / "compose.yaml").read_text())


def mismatches(compose: dict, topology: dict) -> list[str]:
    """Every way compose.yaml departs from the script; empty when they agree."""
    found = []
    services = compose["services"]
    if list(services) != list(topology["commands"]):
        found.append(f"services: compose {list(services)} vs script {list(topology['commands'])}")
    for name, command in topology["commands"].items():
        if name in services and services[name].get("command", []) != command:
            found.append(f"{name}.command: compose {services[name].get('command')} vs script {command}")
    for name, expected in topology["environment"].items():
        declared = {k: str(v) for k, v in (services.get(name, {}).get("environment") or {}).items()}
        if {k: declared.get(k) for k in expected} != expected:
            found.append(f"{name}.environment: compose {declared} lacks script's {expected}")
    ports = topology["ports"]
    published = {name: [str(p).split(":")[-1] for p in s.get("ports", [])] for name, s in services.items()}
    for name in ("api", "mlflow"):
        if published.get(name) != [ports[name]]:
            found.append(f"{name}.ports: compose publishes {published.get(name)}, script uses {ports[name]}")
    for name in INTERNAL:
        if published.get(name):
            found.append(f"{name}.ports: internal service published {published[name]}")
    return found


def test_compose_matches_the_script(compose, topology):
    assert mismatches(compose, topology) == []
    assert set(compose["services"]) == {"postgres", "mlflow", "ray-head", "ray-worker", "api"}


def test_ports_appear_in_the_commands(topology):
    ports, commands = topology["ports"], {n: " ".join(c) for n, c in topology["commands"].items()}
    assert f"--port={ports['ray-head']}" in commands["ray-head"]
    assert f"--ray-client-server-port={ports['ray-client']}" in commands["ray-head"]
    assert f"--address=ray-head:{ports['ray-head']}" in commands["ray-worker"]
    assert f"@postgres:{ports['postgres']}/" in commands["mlflow"]
    assert f"--port {ports['mlflow']}" in commands["mlflow"] and f"--port {ports['api']}" in commands["api"]


@pytest.mark.parametrize(
    "drift",
    [
        lambda c: c["services"]["mlflow"]["command"].__setitem__(-1, "4"),  # --workers 4
        lambda c: c["services"]["api"].__setitem__("ports", ["8001:8001"]),
        lambda c: c["services"]["mlflow"]["environment"].pop("MLFLOW_SERVER_ENABLE_JOB_EXECUTION"),
        lambda c: c["services"].pop("ray-worker"),
        lambda c: c["services"]["ray-head"].__setitem__("ports", ["6379:6379"]),
    ],
)
def test_the_check_notices_a_drift(compose, topology, drift):
    drifted = copy.deepcopy(compose)
    drift(drifted)
    assert mismatches(drifted, topology)


def test_native_profile_differs_only_in_hosts_paths_and_names():
    native = {name: cmd for name, *cmd in script("commands", "native")}
    assert native["mlflow"][:2] == ["mlflow", "server"] and "127.0.0.1" in native["mlflow"]
    assert "--address=127.0.0.1:6380" in native["ray-worker"]
    assert native["api"][-1].startswith("alembic upgrade head && exec hjepa serve")
    env = {name: dict(a.split("=", 1) for a in e) for name, *e in script("environment", "native")}
    assert env["mlflow"]["MLFLOW_AUTH_CONFIG_PATH"].endswith("/mlflow-auth.ini")
    assert "MLFLOW_AUTH_ADMIN_PASSWORD" not in env["mlflow"]  # read from a file at launch, never printed
    assert env["api"]["HJEPA_DATABASE_URL"] == "postgresql+psycopg://postgres@127.0.0.1:5432/hjepa_topology"


def test_scaled_workers_need_no_fixed_names_or_ports(compose):
    worker = compose["services"]["ray-worker"]
    assert "container_name" not in worker and "ports" not in worker  # `--scale ray-worker=N` works
    for name in ("ray-head", "ray-worker", "api"):  # every node reaches the artifact store
        assert "artifacts:/data/artifacts" in compose["services"][name]["volumes"]


# -- MLflow answers no anonymous request -------------------------------------------------------
def test_mlflow_runs_the_basic_auth_app_with_the_scripts_configuration(compose, topology):
    assert topology["commands"]["mlflow"][2:4] == ["--app-name", "basic-auth"]
    mlflow = compose["services"]["mlflow"]
    target = mlflow["environment"]["MLFLOW_AUTH_CONFIG_PATH"]
    assert {"source": "mlflow-auth", "target": target} in mlflow["configs"]
    ini = subprocess.run(["bash", str(SCRIPT), "auth-ini", "compose"], capture_output=True, text=True, check=True,
                         env=CLEAN_ENV).stdout
    assert compose["configs"]["mlflow-auth"]["content"] == ini
    assert "default_permission = READ" in ini  # members read; only the service account writes the sweeps
    auth_db = ini.split("database_uri = sqlite:///", 1)[1].splitlines()[0]
    assert any(auth_db.startswith(v.split(":")[1] + "/") for v in mlflow["volumes"])  # the accounts persist


def test_every_mlflow_client_has_the_service_accounts_credentials(compose, topology):
    user = topology["environment"]["mlflow"]["MLFLOW_AUTH_ADMIN_USERNAME"]
    password = topology["environment"]["mlflow"]["MLFLOW_AUTH_ADMIN_PASSWORD"]
    assert password.startswith("${MLFLOW_PASSWORD:?")  # a secret from .env, not a default
    for name in ("ray-head", "ray-worker", "api"):
        env = compose["services"][name]["environment"]
        assert (env["MLFLOW_TRACKING_USERNAME"], env["MLFLOW_TRACKING_PASSWORD"]) == (user, password), name


def test_the_native_scripts_output_holds_no_secret(tmp_path):
    env = {**CLEAN_ENV, "TOPOLOGY_DIR": str(tmp_path)}
    (tmp_path / "mlflow-password").write_text("not-to-be-printed-0123456789\n")
    printed = "".join(subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, check=True,
                                     env=env).stdout for args in (["env"], ["environment", "native"]))
    assert "not-to-be-printed" not in printed
    # eval'ed, the env lines give the CLI the service account's password, read from its file
    shell = subprocess.run(["bash", "-c", f'eval "$(bash {SCRIPT} env)"; echo "$MLFLOW_TRACKING_USERNAME:$MLFLOW_TRACKING_PASSWORD"'],
                           capture_output=True, text=True, check=True, env=env).stdout
    assert shell.strip() == "hjepa:not-to-be-printed-0123456789"


# -- the test override: the same stack on the host's network (scripts/compose-test.sh) -------------
class ComposeLoader(yaml.SafeLoader):
    """YAML with compose's merge tags: `!reset` / `!override` values are read as they are."""


for tag in ("!reset", "!override"):
    ComposeLoader.add_constructor(tag, lambda loader, node: (
        loader.construct_sequence(node) if isinstance(node, yaml.SequenceNode)
        else loader.construct_mapping(node) if isinstance(node, yaml.MappingNode) else loader.construct_scalar(node)))


def load_compose(name: str) -> dict:
    return yaml.load((ROOT / name).read_text(), Loader=ComposeLoader)


@pytest.fixture(scope="module")
def on_the_host():
    """compose.yaml with compose.test.yaml laid over it, service by service, as compose merges them
    for these keys (a command replaces, environment entries override one by one)."""
    base = load_compose("compose.yaml")
    override = load_compose("compose.test.yaml")
    merged = copy.deepcopy(base)
    for name, service in override["services"].items():
        target = merged["services"][name]
        for key, value in service.items():
            if key == "environment":
                target["environment"] = {**target.get("environment", {}), **value}
            else:
                target[key] = value
    return base, override, merged


def test_the_test_override_is_compose_with_the_scripts_compose_test_profile(on_the_host):
    _, _, merged = on_the_host
    profile = {
        "commands": {name: cmd for name, *cmd in script("commands", "compose-test")},
        "environment": {name: dict(a.split("=", 1) for a in env)
                        for name, *env in script("environment", "compose-test")},
        "ports": dict(row[0].split("=") for row in script("ports", "compose-test")),
    }
    postgres = merged["services"]["postgres"].pop("command")  # the image's server; the script has none
    assert postgres == ["postgres", "-c", "listen_addresses=127.0.0.1"]
    found = [m for m in mismatches(merged, profile) if ".ports" not in m]  # published nowhere: next test
    assert found == []


def test_the_test_override_uses_the_hosts_network_and_no_port_of_the_machine(on_the_host):
    base, override, merged = on_the_host
    ports = dict(row[0].split("=") for row in script("ports", "compose-test"))
    assert not set(ports.values()) & {"5432", "5000", "6379", "6380", "8000", "10001"}  # the machine's and compose's
    for name, service in merged["services"].items():
        assert service["network_mode"] == "host", name
        assert "networks" not in service, name
        assert {h.split(":")[0] for h in service["extra_hosts"]} == {"postgres", "mlflow", "ray-head"}
        assert all(h.endswith(":127.0.0.1") for h in service["extra_hosts"])
    assert "networks" not in override
    assert set(override["services"]) == set(base["services"])
    assert merged["services"]["postgres"]["environment"]["PGPORT"] == ports["postgres"]
    assert f"localhost:{ports['mlflow']}/health" in " ".join(merged["services"]["mlflow"]["healthcheck"]["test"])
    assert f"('localhost', {ports['ray-head']})" in " ".join(merged["services"]["ray-head"]["healthcheck"]["test"])
    assert f"localhost:{ports['api']}/ready" in " ".join(merged["services"]["api"]["healthcheck"]["test"])
    for name in ("api", "mlflow"):
        assert override["services"][name]["ports"] == []  # `!reset []`: nothing published on the host's network


def test_the_test_builds_hand_pip_the_ca_bundle_as_a_secret_only(on_the_host):
    _, override, merged = on_the_host
    for name in ("mlflow", "ray-head", "ray-worker", "api"):
        build = merged["services"][name]["build"]
        assert build["network"] == "host" and build["secrets"] == ["pip-ca"], name
        assert "CA" not in " ".join(build.get("args", {})).upper(), name  # never a build argument
    assert set(override["secrets"]) == {"pip-ca"}
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "--mount=type=secret,id=pip-ca" in dockerfile  # mounted for the RUN steps that need it
    copied = [line for line in dockerfile.splitlines() if line.split(" ", 1)[0] in ("COPY", "ADD")]
    assert copied and not [line for line in copied if "ca" in line.split() or "cert" in line.lower()]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0 or not shutil.which("setpriv"),
                    reason="runs the script as an unprivileged user, which needs root and setpriv")
def test_the_compose_test_says_loudly_that_it_did_not_run_for_a_user_without_docker():
    """Another user, without root or Docker access, gets the NOT RUN banner (a failure under CI), not a
    permission error on the machine-wide lock that root's runs leave behind."""
    work = Path(tempfile.mkdtemp(dir="/tmp"))
    try:
        (work / "scripts").mkdir()
        shutil.copy(ROOT / "scripts" / "compose-test.sh", work / "scripts")
        for path in (work, work / "scripts", work / "scripts" / "compose-test.sh"):
            path.chmod(0o777)
        user = ["setpriv", "--reuid=nobody", "--regid=nogroup", "--clear-groups", "env", "-i", "PATH=/usr/bin:/bin",
                "HOME=/tmp"]
        for ci, code in ((False, 0), (True, 1)):
            run = subprocess.run([*user, *(["CI=true"] if ci else []), "bash", "scripts/compose-test.sh"], cwd=work,
                                 capture_output=True, text=True, timeout=120)
            assert run.returncode == code, run.stderr
            assert "COMPOSE TEST NOT RUN: not root, and no access to a Docker engine" in run.stderr
            assert "Permission denied" not in run.stderr
    finally:
        shutil.rmtree(work, ignore_errors=True)
