"""docker/: no Docker engine runs here, so check what can be checked without one: the compose file
parses and has its services, every swiftdiff command in it is one the CLI accepts, and the image
installs what pyproject.toml asks for."""

import re
import tomllib
from pathlib import Path

import pytest
import yaml
from packaging.specifiers import SpecifierSet
from sqlalchemy.engine import make_url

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


def test_the_services_agree_with_each_other_and_with_the_specs():
    """What an edit of one service can break in another: the URL the swiftdiff services use names
    the database, user and password the postgres service creates; the workers' and the health
    check's default study is the one the default spec of `create` makes; every swiftdiff service
    shares one home and waits for a healthy database; the dashboard is published on loopback only."""
    services = compose()["services"]
    database = services["postgres"]["environment"]
    for name, service in services.items():
        if not service.get("image", "").startswith("swiftdiff"):
            continue
        url = make_url(with_defaults([service["environment"]["SWIFTDIFF_STORAGE"]])[0])
        assert (url.username, url.database) == (database["POSTGRES_USER"], database["POSTGRES_DB"]), name
        assert url.host == "postgres", name
        assert url.password == database["POSTGRES_PASSWORD"], name  # the same ${POSTGRES_PASSWORD}
        assert service["depends_on"]["postgres"]["condition"] == "service_healthy", name
        home = service["environment"]["SWIFTDIFF_HOME"]
        assert any(volume.endswith(f":{home}") for volume in service["volumes"]), name
    create = build_parser().parse_args(with_defaults(services["create"]["command"]))
    spec_name = yaml.safe_load((DOCKER.parent / create.spec).read_text())["name"]
    for name, command in swiftdiff_commands():
        if "--study" in command:
            assert command[command.index("--study") + 1] == spec_name, name
    assert all(port.startswith("127.0.0.1:") for port in services["dashboard"]["ports"])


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


def test_the_object_store_is_optional_and_where_the_workers_look_for_it():
    """The S3 gateway runs only under its profile; the swiftdiff services' default endpoint names
    its service and port, and both sides take their keys from the same two variables."""
    services = compose()["services"]
    objects = services["objects"]
    assert objects["profiles"] == ["object-store"]
    port = next(word.split("=")[1] for word in objects["command"] if word.startswith("-s3.port="))
    assert objects["ports"] == [f"{port}:{port}"]
    for name, service in services.items():
        if service.get("image", "").startswith("swiftdiff"):
            environment = service["environment"]
            assert with_defaults([environment["AWS_ENDPOINT_URL"]]) == [f"http://objects:{port}"], name
            assert environment["AWS_ACCESS_KEY_ID"].startswith("${S3_ACCESS_KEY"), name
            assert environment["AWS_SECRET_ACCESS_KEY"].startswith("${S3_SECRET_KEY"), name
    assert objects["environment"]["AWS_ACCESS_KEY_ID"].startswith("${S3_ACCESS_KEY")
    assert objects["environment"]["AWS_SECRET_ACCESS_KEY"].startswith("${S3_SECRET_KEY")
