"""The container files (issue 11, items 2-3), checked without a Docker engine (none runs here).

- every ``COPY`` source exists and the dependency layers come before the code (editing code reinstalls nothing);
- the extras the images install exist in pyproject.toml, and the requirements list is what pyproject says;
- the entrypoint is ``python -m taravln_local.eval`` and that module runs; the user is not root; HF_HOME is on a volume;
- compose.yaml references only defined services and volumes, waits on health checks, and its evaluation
  command parses with the real ``run`` parser and model_args;
- hadolint passes both Dockerfiles where it is installed.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
DOCKERFILES = [DOCKER / "Dockerfile", DOCKER / "Dockerfile.cpu"]
sys.path.insert(0, str(DOCKER))
from requirements_from_pyproject import requirements  # noqa: E402


def instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) per instruction, continuation lines joined, comments and heredocs skipped."""
    out, buf = [], ""
    for line in path.read_text().splitlines():
        if not buf and (not line.strip() or line.lstrip().startswith("#")):
            continue
        buf += line.rstrip("\\").rstrip() + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            word, _, rest = buf.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
            buf = ""
    return out


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
def test_every_copy_source_exists_and_dependencies_install_before_the_code(path):
    steps = instructions(path)
    copies = [(i, shlex.split(args)) for i, (word, args) in enumerate(steps) if word == "COPY"]
    assert copies
    for _, words in copies:
        sources = [w for w in words if not w.startswith("--")][:-1]
        for src in sources:
            assert (ROOT / src).exists(), f"{path.name}: COPY {src} does not exist"
    code_at = next(i for i, words in copies if "taravln_local" in words)
    deps_at = next(i for i, (word, args) in enumerate(steps) if word == "RUN" and "-r /tmp/requirements.txt" in args)
    assert deps_at < code_at  # the dependency layer does not see the code
    before = {w for i, words in copies if i < deps_at for w in words}
    assert not before & {"taravln_local", "prompts", "model_cards", "README.md"}
    install = next(args for word, args in steps[code_at:] if word == "RUN" and "pip install" in args)
    assert "--no-deps" in install


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
def test_the_image_runs_the_cli_as_a_non_root_user_with_the_model_cache_on_a_volume(path):
    steps = instructions(path)
    words = [w for w, _ in steps]
    assert steps[words.index("ENTRYPOINT")][1] == '["python", "-m", "taravln_local.eval"]'
    user = [a for w, a in steps if w == "USER"]
    assert user and user[-1].split(":")[0] not in ("root", "0")
    assert words.index("USER") < words.index("ENTRYPOINT")
    env = " ".join(a for w, a in steps if w == "ENV")
    hf_home = re.search(r"HF_HOME=(\S+)", env).group(1)
    volumes = [v for w, a in steps if w == "VOLUME" for v in re.findall(r'"([^"]+)"', a)]
    assert any(hf_home.startswith(v + "/") for v in volumes), (hf_home, volumes)
    extras = [m for _, a in steps for m in re.findall(r"pyproject\.toml ([a-z,]+)", a)]
    assert extras and requirements(str(ROOT / "pyproject.toml"), extras[0].split(","))  # every extra exists
    proc = subprocess.run([sys.executable, "-m", "taravln_local.eval", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "run" in proc.stdout


def test_the_requirements_list_is_the_core_plus_the_extras_and_an_unknown_extra_is_refused(tmp_path):
    reqs = requirements(str(ROOT / "pyproject.toml"), ["hf", "openai"])
    assert reqs[0].startswith("pillow") and "httpx>=0.27" in reqs and any(r.startswith("transformers") for r in reqs)
    assert len(reqs) == len(set(reqs))
    proc = subprocess.run([sys.executable, str(DOCKER / "requirements_from_pyproject.py"),
                           str(ROOT / "pyproject.toml"), "hf,nope"], capture_output=True, text=True, timeout=30)
    assert proc.returncode != 0 and "unknown extras ['nope']" in proc.stderr


# ---------------------------------------------------------------------------------------- compose.yaml
yaml = pytest.importorskip("yaml")
COMPOSE = yaml.safe_load((DOCKER / "compose.yaml").read_text())


def _defaults(text: str) -> str:
    """Compose's interpolation with every variable at its default (``${X:-d}`` -> d, ``${X}`` -> '')."""
    return re.sub(r"\$\{[A-Z0-9_]+(?::?-([^}]*))?\}", lambda m: m.group(1) or "", text)


def test_compose_references_only_defined_services_and_volumes():
    services, volumes = COMPOSE["services"], set(COMPOSE.get("volumes") or {})
    for name, svc in services.items():
        for dep in svc.get("depends_on") or {}:
            assert dep in services, f"{name} depends on undefined service {dep}"
        for mount in svc.get("volumes") or []:
            source = mount.split(":")[0]
            if not source.startswith(("/", ".", "$")):
                assert source in volumes, f"{name} mounts undefined volume {source}"
        build = svc.get("build")
        if build:
            assert (DOCKER / build["context"] / build["dockerfile"]).resolve().exists()
    assert set(services) >= {"navigator", "translator", "evaluation"}


def test_the_evaluation_waits_for_healthy_servers_and_points_at_them():
    services = COMPOSE["services"]
    for server in ("navigator", "translator"):
        check = services[server]["healthcheck"]
        assert "/health" in " ".join(check["test"]) and check.get("start_period")
        assert "--tensor-parallel-size" in services[server]["command"]
    deps = services["evaluation"]["depends_on"]
    assert deps["navigator"]["condition"] == "service_healthy"
    assert deps["translator"] == {"condition": "service_healthy", "required": False}
    mounts = [_defaults(m) for m in services["evaluation"]["volumes"]]
    assert {m.split(":")[1] for m in mounts} == {"/data", "/out", "/cache"}
    assert services["navigator"]["environment"]["HF_HOME"].startswith("/cache/")  # the shared models volume


def test_the_evaluation_command_parses_with_the_real_cli_and_backend_args():
    from taravln_local.backends.base import parse_model_args
    from taravln_local.backends.openai_chat import KNOWN_ARGS
    from taravln_local.eval.cli import build_parser

    argv = shlex.split(_defaults(COMPOSE["services"]["evaluation"]["command"]))
    ns = build_parser().parse_args(argv)
    assert (ns.command, ns.dataset, ns.model) == ("run", "/data", "openai")
    args = parse_model_args(ns.model_args)
    assert set(args) <= set(KNOWN_ARGS)
    host = re.match(r"http://([a-z]+):", args["base_url"]).group(1)
    assert host in COMPOSE["services"] and args["vlm"] == args["llm"]  # one server, both roles by default
    served = re.search(r"--model (\S+)", _defaults(COMPOSE["services"][host]["command"])).group(1)
    assert args["vlm"] == served  # the name the run asks for is the one the server serves


@pytest.mark.skipif(shutil.which("hadolint") is None, reason="hadolint not installed")
@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.name)
def test_hadolint_passes(path):
    proc = subprocess.run(["hadolint", str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
