"""docker/: no Docker engine runs here, so check what can be checked without one: the compose file
parses and has its services, every swiftdiff command in it is one the CLI accepts, and the image
installs what pyproject.toml asks for."""

import re
import tomllib
from pathlib import Path

import pytest
import yaml
from packaging.specifiers import SpecifierSet

from swiftdiff.cli import build_parser

DOCKER = Path(__file__).parent.parent / "docker"
PYPROJECT = tomllib.loads((DOCKER.parent / "pyproject.toml").read_text())


def compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def with_defaults(words: list[str]) -> list[str]:
    """${NAME:-default} as compose fills it when NAME is unset."""
    return [re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", word) for word in words]


def swiftdiff_commands() -> list[tuple[str, list[str]]]:
    commands = []
    for name, service in compose()["services"].items():
        if service.get("image", "").startswith("swiftdiff"):
            commands.append((name, with_defaults(service["command"])))
            check = service.get("healthcheck", {}).get("test", [])
            if check[1:2] == ["swiftdiff-study"]:
                commands.append((f"{name} healthcheck", with_defaults(check[2:])))
    return commands


def test_the_compose_file_has_its_services():
    services = compose()["services"]
    assert {"postgres", "create", "worker", "dashboard"} <= set(services)
    for name in ("postgres", "worker", "dashboard"):
        assert "test" in services[name]["healthcheck"], name
    (gpu,) = services["worker"]["deploy"]["resources"]["reservations"]["devices"]
    assert gpu["driver"] == "nvidia" and "gpu" in gpu["capabilities"]
    for name in ("create", "worker", "dashboard"):
        assert "shared:/data" in services[name]["volumes"]
        assert services[name]["environment"]["SWIFTDIFF_STORAGE"].startswith("postgresql://swiftdiff:")
        assert services[name]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert services["dashboard"]["ports"] == ["127.0.0.1:8080:8080"]


@pytest.mark.parametrize(("service", "command"), swiftdiff_commands(), ids=lambda value: str(value)[:30])
def test_every_service_command_is_one_the_cli_accepts(service, command, capsys):
    parser = build_parser()
    args = parser.parse_args(command)
    assert hasattr(args, "action"), service
    with pytest.raises(SystemExit) as done:
        parser.parse_args([command[0], "--help"])
    assert done.value.code == 0 and command[0] in capsys.readouterr().out


def test_the_image_installs_what_pyproject_asks():
    dockerfile = (DOCKER / "Dockerfile").read_text()
    torch_version = re.search(r"ARG TORCH_VERSION=(\S+)", dockerfile).group(1)
    (torch_requirement,) = [dep for dep in PYPROJECT["project"]["dependencies"] if dep.startswith("torch")]
    assert torch_version in SpecifierSet(torch_requirement.removeprefix("torch"))
    extras = re.search(r'pip install "\.\[([\w,]+)\]"', dockerfile).group(1).split(",")
    assert set(extras) <= set(PYPROJECT["project"]["optional-dependencies"]) and "postgresql" in extras
    entrypoint = re.search(r'ENTRYPOINT \["([\w-]+)"\]', dockerfile).group(1)
    assert entrypoint in PYPROJECT["project"]["scripts"]
    for source in ("pyproject.toml", "swiftdiff", "studies"):
        assert re.search(rf"^COPY .*\b{source}\b", dockerfile, re.MULTILINE), source
    assert PYPROJECT["project"]["requires-python"] == ">=3.11" and "FROM python:3.11" in dockerfile
