"""The secured configs are generated, and the policy they come from matches the code.

The committed files under deploy/zenoh/secured/ and the table in deploy/README.md must be what
``tmsbot acl generate`` writes now: a key added to schemas/keys.py fails here until they are
regenerated. Each service's consumed keys must be exactly the registry names its source
mentions (beyond the ones it owns), so a new subscription cannot be left out of the access
control, nor a grant outlive its subscription.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
import zenoh

from tmsbot.schemas.keys import REGISTRY
from tmsbot.services.security.acl import SECURED_DIR, generated_files, stale
from tmsbot.services.security.policy import (
    USERS,
    check_policy,
    engage_keys,
    may_put,
    user,
)

from support import REPO

#: The source folder of each service user (the operator, observer: tools, reading everything).
SOURCES = {
    "sim": "sim",
    "camera": "services/camera",
    "head-tracker": "services/head_tracker",
    "calibrator": "services/calibrator",
    "ik-solver": "services/ik_solver",
    "motion-compensator": "services/motion_compensator",
    "robot-driver": "services/robot_driver",
    "supervisor": "services/supervisor",
    "stimulator": "services/stimulator",
    "navigator": "services/navigator",
    "ur-emulator": "sim/ur_emulator.py",
    "phantom": "services/evaluation/node.py",
}


def test_the_committed_configs_and_table_are_the_generated_ones():
    assert stale(REPO) == [], "run `tmsbot acl generate` from the repository root"


@pytest.mark.parametrize("name", sorted(generated_files()))
def test_generated_configs_load_in_zenoh(name):
    if not name.endswith(".json5"):
        return
    conf = zenoh.Config.from_file(str(REPO / SECURED_DIR / name))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_every_registry_key_has_exactly_one_owner():
    check_policy()
    for name in REGISTRY:
        owners = [u.name for u in USERS if name in may_put(u)]
        assert len(owners) == 1, (name, owners)
    assert set(engage_keys()).isdisjoint(REGISTRY)


def _registry_names_in(folder: Path) -> set[str]:
    names = set()
    for path in folder.rglob("*.py") if folder.is_dir() else [folder]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in REGISTRY:
                names.add(node.value)
    return names


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_a_service_consumes_exactly_the_keys_its_source_names(name):
    u = user(name)
    mentioned = _registry_names_in(REPO / SOURCES[name])
    used = {n for n in mentioned if n not in u.owns and not n.endswith("/health")}
    assert set(u.consumes) == used, (
        f"{name}'s source names {sorted(used)}; services/security/policy.py lists "
        f"{sorted(u.consumes)}: update its `consumes`, then run `tmsbot acl generate`"
    )


def test_every_service_of_the_cli_and_the_stack_has_a_user():
    from tmsbot.services.service import SERVICES

    assert set(SERVICES) <= {u.name for u in USERS}
    assert set(SOURCES) | {"recorder", "operator", "observer"} == {u.name for u in USERS}


def test_the_example_dictionary_holds_every_user_and_only_placeholders():
    lines = (REPO / SECURED_DIR / "users.txt").read_text().splitlines()
    users = dict(line.split(":", 1) for line in lines if line)
    assert set(users) == {u.name for u in USERS}
    assert all(p.startswith("change-me-") for p in users.values())


def test_the_tls_router_binds_each_user_to_its_hosts_and_refuses_plain_tcp():
    conf = zenoh.Config.from_file(str(REPO / SECURED_DIR / "router-tls.json5"))
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    subjects = json.loads(conf.get_json("access_control/subjects"))
    assert {s["id"]: s["cert_common_names"] for s in subjects}["camera"] == ["camera-pc"]


def test_the_readme_points_at_the_table():
    readme = (REPO / "README.md").read_text()
    assert "deploy/README.md#who-may-do-what" in readme
