"""``tmsbot demo --secured`` wiring: every process a client of the secured router, its own user."""

from __future__ import annotations

import json
import stat

from tmsbot.services.demo.run import DemoOptions, demo_stack
from tmsbot.services.security.lab import (
    ALLOW_EXAMPLE_ENV,
    example_passwords,
    lab_passwords,
    read_passwords,
    refuse_example_passwords,
    secure_demo_stack,
    state_dir,
)
from tmsbot.services.security.policy import BY_NAME


def test_the_secured_demo_stack_logs_every_process_in_as_itself(tmp_path):
    options = DemoOptions(out=tmp_path)
    assert options.secured  # the default
    stack = demo_stack(options, 7999)
    operator = secure_demo_stack(stack, tmp_path, 7999, tmp_path / "secrets")
    users = read_passwords(tmp_path / "secrets" / "users.txt")
    assert set(users) == set(BY_NAME)
    assert stat.S_IMODE((tmp_path / "secrets" / "users.txt").stat().st_mode) == 0o600
    for spec in stack.process:
        if spec.name == "router":
            assert spec.command[:4] == [
                "tmsbot",
                "router",
                "-c",
                str(tmp_path / "zenoh" / "router.json5"),
            ]
            continue
        assert spec.env["TMSBOT_BUS_USER"] == spec.name
        assert spec.env["TMSBOT_BUS_PASSWORD"] == users[spec.name]
    env = stack.stack.env
    assert (env["TMSBOT_BUS_MODE"], env["TMSBOT_BUS_LISTEN"]) == ("client", "[]")
    client = json.loads((tmp_path / "zenoh" / "client.json5").read_text())
    assert env["TMSBOT_BUS_CONFIG_FILE"] == str(tmp_path / "zenoh" / "client.json5")
    assert client["transport"]["auth"]["usrpwd"]["user"] == "supervisor"
    # The supervisor starts a process with the stack's env and its own: no key in both.
    for spec in stack.process:
        assert not set(spec.env) & set(env), spec.name
    assert operator["user"] == "operator" and operator["password"] == users["operator"]
    router = json.loads((tmp_path / "zenoh" / "router.json5").read_text())
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(
        (tmp_path / "secrets" / "users.txt").resolve()
    )
    assert router["access_control"]["default_permission"] == "deny"


def test_passwords_are_made_at_the_first_start_and_kept_in_the_state_folder(tmp_path, monkeypatch):
    """No set-up: the first secured start makes every user's password in the user's state
    folder (mode 700, files 600, outside the repository); the next start uses the same ones;
    another state folder gets others, and an example password is never kept."""
    state = tmp_path / "state"
    monkeypatch.setenv("TMSBOT_STATE_DIR", str(state))
    assert state_dir() == state

    def start(run: str) -> dict:
        return secure_demo_stack(demo_stack(DemoOptions(out=tmp_path / run), 7999),
                                 tmp_path / run, 7999)  # fmt: skip

    first, second = start("a"), start("b")
    assert first["password"] == second["password"]
    kept = read_passwords(state / "secrets" / "users.txt")
    assert set(kept) == set(BY_NAME) and not example_passwords(kept)
    assert stat.S_IMODE((state / "secrets").stat().st_mode) == 0o700
    assert stat.S_IMODE((state / "secrets" / "observer.env").stat().st_mode) == 0o600
    other, _ = lab_passwords(tmp_path / "other")
    assert other["operator"] != first["password"]
    (state / "secrets" / "users.txt").write_text("".join(f"{n}:change-me-{n}\n" for n in kept))
    fresh, _ = lab_passwords()
    assert not example_passwords(fresh)


def test_a_router_refuses_the_example_passwords_outside_tests(tmp_path, monkeypatch):
    users = tmp_path / "users.txt"
    users.write_text("sim:change-me-sim\nobserver:change-me-observer\n")
    usrpwd = json.dumps({"dictionary_file": str(users)})
    monkeypatch.delenv(ALLOW_EXAMPLE_ENV, raising=False)
    why = refuse_example_passwords(usrpwd)
    assert why is not None and "example passwords" in why and "observer, sim" in why
    monkeypatch.setenv(ALLOW_EXAMPLE_ENV, "1")
    assert refuse_example_passwords(usrpwd) is None
    monkeypatch.delenv(ALLOW_EXAMPLE_ENV)
    users.write_text("sim:Xq3v\n")
    assert refuse_example_passwords(usrpwd) is None
    assert refuse_example_passwords(None) is None
