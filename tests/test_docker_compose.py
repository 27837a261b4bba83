"""docker/compose.yaml against the code it runs (no Docker engine needed).

GIVEN the compose files, the Dockerfile and the package's real entry points
THEN each service runs a module (or console script) that exists, whose argparse accepts the
     flags given; the links meet (the sim's HIL and sync ports, the autopilot's onboard and
     GCS links and their PX4 default ports, the companion's onboard port), every host named
     in a flag is a service, the GCS link is published on UDP 14550 for QGroundControl, the
     Zenoh router's config loads and every Zenoh client connects to it, the files the
     commands name are in the image, and the containerised autopilot gets the same airframe
     parameters `sitl up` hands it.
"""

import argparse
import ast
import importlib
import importlib.metadata
import importlib.util
import ipaddress
import json
import tomllib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
DOCKER = ROOT / "docker"
COMPOSE = yaml.safe_load((DOCKER / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]
OURS = [name for name, svc in SERVICES.items() if svc.get("image", "").startswith("monoflight")]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SCRIPTS = PYPROJECT["project"]["scripts"]
PACKAGES = PYPROJECT["tool"]["setuptools"]["packages"]


class _Parsed(Exception):
    """Raised by the patched parse_args with the namespace it parsed."""


def entry_module(argv):
    """(module name, arguments) of a service command: `python -m MOD ...` or a console
    script from pyproject.toml. For a package, the module its __main__ takes main from."""
    if argv[:2] == ["python", "-m"]:
        name, rest = argv[2], argv[3:]
        spec = importlib.util.find_spec(name)
        assert spec is not None, f"python -m {name}: no such module"
        if spec.submodule_search_locations:  # a package: follow its __main__.py
            main_py = Path(spec.submodule_search_locations[0]) / "__main__.py"
            assert main_py.exists(), f"python -m {name}: the package has no __main__.py"
            tree = ast.parse(main_py.read_text())
            froms = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                     and any(a.name == "main" for a in n.names)]
            assert froms, f"{main_py}: does not import a main()"
            return froms[0], rest
        return name, rest
    assert argv[0] in SCRIPTS, f"{argv[0]}: neither `python -m` nor a console script"
    return SCRIPTS[argv[0]].split(":")[0], argv[1:]


def parse(service, monkeypatch):
    """The argparse namespace the service's real entry point makes of its command."""
    argv = SERVICES[service]["command"]
    modname, rest = entry_module(argv)
    mod = importlib.import_module(modname)
    try:
        if hasattr(mod, "build_parser"):
            return mod.build_parser().parse_args(rest)
        original = argparse.ArgumentParser.parse_args

        def capture(self, args=None, namespace=None):
            raise _Parsed(original(self, args, namespace))

        with monkeypatch.context() as mp:
            mp.setattr(argparse.ArgumentParser, "parse_args", capture)
            try:
                mod.main(rest)
            except _Parsed as parsed:
                return parsed.args[0]
        pytest.fail(f"{modname}.main did not parse its arguments")
    except SystemExit as exc:
        pytest.fail(f"{service}: {' '.join(argv)}: argparse refused it (exit {exc.code})")


def hostport(s):
    host, port = s.rsplit(":", 1)
    return host, int(port)


def default_port(parser, dest):
    return hostport(parser.get_default(dest))[1]


def test_the_root_compose_file_includes_the_docker_one():
    root = yaml.safe_load((ROOT / "compose.yaml").read_text())
    assert root["include"] == ["docker/compose.yaml"]


def test_one_image_from_python_slim_runs_every_service_but_the_router():
    assert set(OURS) >= {"sim", "autopilot_shim", "companion", "dashboard"}
    assert set(SERVICES) - set(OURS) == {"zenohd"}
    for name in OURS:
        svc = SERVICES[name]
        assert svc["image"] == "monoflight:latest"
        assert svc["build"] == {"context": "..", "dockerfile": "docker/Dockerfile"}
    context = (DOCKER / "..").resolve()
    assert (context / "pyproject.toml").exists() and (context / "docker/Dockerfile").exists()
    df = (DOCKER / "Dockerfile").read_text().splitlines()
    assert df[[i for i, ln in enumerate(df) if ln.startswith("FROM")][0]] == \
        "FROM python:3.11-slim"
    assert "WORKDIR /app" in df and "COPY . /app" in df
    assert any(ln.strip().startswith("RUN pip install .") for ln in df)
    ignored = (DOCKER / "Dockerfile.dockerignore").read_text().split()
    assert ".venv" in ignored and ".git" in ignored


@pytest.mark.parametrize("service", OURS)
def test_each_command_is_a_real_entry_point_that_accepts_its_flags(service, monkeypatch):
    ns = parse(service, monkeypatch)
    assert isinstance(ns, argparse.Namespace)


@pytest.mark.parametrize("service", OURS)
def test_each_command_starts_a_module_the_image_installs(service):
    """`pip install .` (the image) installs only the packages pyproject.toml lists: the
    module a service starts (`python -m MOD`, or a console script's module) is in one of
    them, and so is the module its entry point takes main() from."""
    argv = SERVICES[service]["command"]
    started = argv[2] if argv[:2] == ["python", "-m"] else SCRIPTS[argv[0]].split(":")[0]
    for mod in (started, entry_module(argv)[0]):
        assert mod.split(".")[0] in PACKAGES, f"{service}: {mod} is in no shipped package"


def test_the_console_scripts_and_python_m_modules_the_readme_names_exist():
    """`sitl` and `gcs` (console scripts) and every `python -m` process of the README's
    table resolve to a main() in a shipped package."""
    for script, target in SCRIPTS.items():
        mod, func = target.split(":")
        assert mod.split(".")[0] in PACKAGES, script
        assert callable(getattr(importlib.import_module(mod), func)), target
    for mod in ("sim", "autopilot_shim", "companion", "sitl.mocap"):
        modname, _ = entry_module(["python", "-m", mod])
        assert callable(importlib.import_module(modname).main), mod
        assert mod.split(".")[0] in PACKAGES


def test_hosts_named_in_flags_are_services_that_start_first():
    flags = {"sim": ["sim"], "autopilot": ["autopilot_shim"], "sync": ["sim"]}
    for name in OURS:
        argv = SERVICES[name]["command"]
        deps = set(SERVICES[name].get("depends_on", []))
        for i, a in enumerate(argv[:-1]):
            key = a.removeprefix("--")
            if a.startswith("--") and key in flags:
                host, _ = hostport(argv[i + 1])
                assert host in flags[key] and host in deps, f"{name}: {a} {argv[i + 1]}"
            if a == "--zenoh-connect":
                assert argv[i + 1].split("/")[1].split(":")[0] == "zenohd" and "zenohd" in deps


def test_links_meet_on_the_px4_default_ports(monkeypatch):
    from autopilot_shim.daemon import build_parser as autopilot_parser

    ap_defaults = autopilot_parser()
    sim = parse("sim", monkeypatch)
    ap = parse("autopilot_shim", monkeypatch)
    assert sim.host == "0.0.0.0"  # reachable from the other containers
    assert sim.hil_port == 4560 == default_port(ap_defaults, "sim")
    assert hostport(ap.sim) == ("sim", sim.hil_port)
    assert (sim.sync_port, sim.sync_clients) == (4561, 1)  # the companion (or the mocap)
    for link, port in (("onboard_bind", 14580), ("gcs_bind", 18570)):
        assert hostport(getattr(ap, link)) == ("0.0.0.0", port)
        assert default_port(ap_defaults, link) == port
    for link, port in (("onboard_remote", 14540), ("gcs_remote", 14550)):
        host, p = hostport(getattr(ap, link))
        assert p == port == default_port(ap_defaults, link)
        ipaddress.ip_address(host)  # numeric: no name lookup per datagram
    # QGroundControl on the host: UDP 14550 published onto the autopilot's GCS link
    assert f"14550:{hostport(ap.gcs_bind)[1]}/udp" in SERVICES["autopilot_shim"]["ports"]
    mocap = parse("mocap", monkeypatch)
    assert hostport(mocap.sync) == ("sim", sim.sync_port)
    assert hostport(mocap.autopilot) == ("autopilot_shim", hostport(ap.onboard_bind)[1])
    assert SERVICES["mocap"]["profiles"] == ["mocap"]  # not with the companion (one sync slot)


def test_the_companion_joins_the_onboard_link_the_sync_port_and_the_camera(monkeypatch):
    sim = parse("sim", monkeypatch)
    ap = parse("autopilot_shim", monkeypatch)
    comp = parse("companion", monkeypatch)
    assert hostport(comp.autopilot) == ("autopilot_shim", hostport(ap.onboard_bind)[1])
    assert hostport(comp.bind) == ("0.0.0.0", hostport(ap.onboard_remote)[1])  # 14540
    assert hostport(comp.sync) == ("sim", sim.sync_port)
    assert comp.camera == "zenoh" and comp.camera_key == "down"  # the sim's camera name
    assert sim.camera is not None and (ROOT / comp.calib).resolve() == (ROOT / sim.camera).resolve()


def test_zenoh_clients_connect_to_the_router_whose_config_loads(monkeypatch):
    import zenoh

    router = SERVICES["zenohd"]
    version = importlib.metadata.version("eclipse-zenoh")
    assert router["image"] == f"eclipse/zenoh:{version}"  # same protocol release
    host_path, mount = router["volumes"][0].split(":")[:2]
    assert router["command"] == ["-c", mount] and (DOCKER / host_path).exists()
    cfg_text = (DOCKER / host_path).read_text()
    zenoh.Config.from_file(str(DOCKER / host_path))  # zenoh itself accepts the file
    cfg = json.loads(cfg_text)
    assert cfg["mode"] == "router" and cfg["scouting"]["multicast"]["enabled"] is False
    port = hostport(cfg["listen"]["endpoints"][0].split("/", 1)[1])[1]
    assert f"{port}:{port}/tcp" in router["ports"]
    for name in ("sim", "companion", "dashboard"):
        ns = parse(name, monkeypatch)
        assert ns.zenoh_connect == [f"tcp/zenohd:{port}"], name
    assert parse("dashboard", monkeypatch).cmd == "dashboard"
    assert SERVICES["dashboard"]["tty"] is True


def test_files_the_commands_name_are_in_the_image():
    ignored = [ln.strip() for ln in (DOCKER / "Dockerfile.dockerignore").read_text()
               .splitlines() if ln.strip() and not ln.startswith("#")]
    for name in OURS:
        argv = SERVICES[name]["command"]
        for flag, value in zip(argv, argv[1:], strict=False):
            if flag in ("--camera", "--calib", "--params") and value.endswith(".json"):
                assert (ROOT / value).is_file(), f"{name}: {flag} {value}: not in the repo"
                assert value.split("/")[0] not in ignored


def test_the_containerised_autopilot_gets_the_airframe_that_sitl_up_gives_it(monkeypatch):
    from autopilot_shim.params import load_params
    from sim.airframe import autopilot_params, load_airframe
    from sim.scenario import Scenario
    from sitl.launcher import home_params

    sc = Scenario(name="interactive", takeoff_alt_m=1.4, hover_s=1.0)  # as `sitl up`
    want = {**autopilot_params(load_airframe(ROOT / sc.airframe)), **home_params(sc)}
    ap = parse("autopilot_shim", monkeypatch)
    got = load_params(*[str(ROOT / p) for p in ap.params])
    for k, v in want.items():
        assert got[k] == pytest.approx(v), k
