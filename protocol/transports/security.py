"""Zenoh authentication and access control for a secure run (`--secure`).

What it does: the world's embedded router authenticates every client with a
user name and password (Zenoh's `transport/auth/usrpwd`, checked against a
dictionary file) and filters every message through an access-control list
(Zenoh's `access_control`) that denies everything by default. Each robot's
user may publish only its own keys and declare only its own liveliness
token; the recorder's user may listen to the whole run and publish the
orchestrator's events; the viewer's user (`pvfh-view` on another machine) may
listen to the whole run and send nothing. See docs/SECURITY.md for the threat model.

Verified with eclipse-zenoh 1.10.2 (tests/test_security.py): a client with a
wrong password, an unknown user or no credentials is refused at `open`
("Unable to connect to any of [...]"), and ACL subjects matched by
`usernames` filter puts, declarations, liveliness tokens, queries and
replies in both directions. The world's own (in-process) session is not a
transport face of its router, so the ACL never filters it.

Identification: an ACL subject is a user name, which Zenoh only knows for
clients that authenticated with usrpwd (subjects by interface cannot tell two
robots on a board apart; by TLS certificate they need a PKI: docs/SECURITY.md).

Files (all 0600, in a 0700 directory): `<user>.password` (one line),
`<user>.json5` (a client Zenoh config with user and password, usable as
`--config`), `router.dict` (`user:password` lines, the `dictionary_file`).
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from pvfh_swarm.protocol import keys

RECORDER_USER = "recorder"
"""User name of the recorder (the orchestrator's session): listens to the whole run, says an agent ended."""

VIEWER_USER = "viewer"
"""User name of a live view elsewhere (`pvfh-view --connect`): listens to the whole run, publishes nothing."""

OBSERVERS: tuple[str, ...] = (RECORDER_USER, VIEWER_USER)
"""The users that may listen to the whole run."""

ROUTER_USER_PREFIX = "router-"
"""User names starting with this are mesh routers (`pvfh-router --secure`): trusted to carry the whole run."""

DICTIONARY_FILE = "router.dict"
"""Name of the router's user:password dictionary inside a credentials directory."""

PASSWORD_SUFFIX = ".password"
CLIENT_CONFIG_SUFFIX = ".json5"
USER_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")
PASSWORD_BYTES = 24  # entropy of a generated password (bytes; 32 URL-safe characters)


class CredentialError(ValueError):
    """A credentials file that is missing, malformed or readable by others."""


@dataclass(frozen=True, slots=True)
class Credentials:
    """Where the credentials of one run live.

    Attributes:
        directory: The credentials directory (mode 0700).
        dictionary_file: The router's `user:password` dictionary (mode 0600).
        users: User name -> password file (mode 0600), for every user in the dictionary.
    """

    directory: Path
    dictionary_file: Path
    users: Mapping[str, Path]

    def password_file(self, user: str) -> Path:
        """The password file of `user` (KeyError if it has none)."""
        return self.users[user]

    def client_config_file(self, user: str) -> Path:
        """The client Zenoh config (JSON5, user and password) of `user`."""
        return self.directory / f"{check_user(user)}{CLIENT_CONFIG_SUFFIX}"


def robot_user(robot: int) -> str:
    """The user name of robot `robot` (e.g. "robot3")."""
    if not isinstance(robot, int) or isinstance(robot, bool) or robot < 0:
        raise ValueError(f"robot id {robot!r} must be an integer >= 0")
    return f"robot{robot}"


def check_user(user: str) -> str:
    """Return `user` if it is a valid user name (1-64 of A-Z a-z 0-9 _ -), else raise ValueError."""
    if not isinstance(user, str) or not 0 < len(user) <= 64 or not set(user) <= USER_NAME_CHARS:
        raise ValueError(f"user name {user!r} must be 1-64 characters of A-Z, a-z, 0-9, '_' or '-'")
    return user


def _write_private(path: Path, text: str) -> None:
    """Write `text` to `path` so that it is never readable by anyone but the owner."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(tmp, 0o600)  # in case the umask or the file system widened it
    os.replace(tmp, path)


def check_private(path: Path) -> None:
    """Raise CredentialError unless `path` is a regular file readable by its owner only."""
    try:
        st = path.stat()
    except OSError as exc:  # also a symlink loop, a name too long, a file where a folder should be
        why = "no such file" if isinstance(exc, FileNotFoundError) else exc.strerror
        raise CredentialError(f"{path}: {why}") from None
    if not stat.S_ISREG(st.st_mode):
        raise CredentialError(f"{path}: not a regular file")
    if st.st_mode & 0o077:
        raise CredentialError(f"{path}: mode {stat.S_IMODE(st.st_mode):04o} lets others read it; chmod 600 it")


def read_password(path: str | os.PathLike[str]) -> str:
    """The password in `path` (its first line), after checking the file is private (0600).

    Raises:
        CredentialError: The file is missing, readable by group or others, or empty.
    """
    p = Path(path)
    check_private(p)
    lines = p.read_bytes().decode("utf-8", "replace").splitlines()  # a byte not UTF-8 is U+FFFD, refused below
    password = lines[0].strip() if lines else ""
    if not password:
        raise CredentialError(f"{p}: empty password file")
    if ":" in password or "\ufffd" in password or any(c.isspace() for c in password):
        raise CredentialError(f"{p}: a password may contain neither ':' nor whitespace, and is UTF-8 text")
    return password


def _dictionary_text(passwords: Mapping[str, str]) -> str:
    return "".join(f"{user}:{pw}\n" for user, pw in sorted(passwords.items()))


def generate_credentials(
    directory: str | os.PathLike[str],
    robots: Iterable[int],
    *,
    extra_users: Sequence[str] = OBSERVERS,
) -> Credentials:
    """Create (or complete) a credentials directory for a run.

    Every user (`robot<id>` for each robot, plus `extra_users`) gets a
    password file and a client config; the router gets the dictionary of all
    of them. A password file that already exists is kept (an operator may
    have given a board its password), so calling this twice is harmless;
    the dictionary is always rewritten from the password files.

    Args:
        directory: Where the files go (created with mode 0700 if missing).
        robots: The run's robot ids.
        extra_users: More users (default: the recorder and the viewer).

    Returns:
        The paths of what was written.

    Raises:
        CredentialError: An existing password file is readable by others or malformed.
    """
    d = Path(directory)
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    users = [robot_user(r) for r in robots] + [check_user(u) for u in extra_users]
    if len(set(users)) != len(users):
        raise ValueError(f"duplicate user names in {users}")
    passwords: dict[str, str] = {}
    files: dict[str, Path] = {}
    for user in users:
        path = d / f"{user}{PASSWORD_SUFFIX}"
        if path.exists():
            passwords[user] = read_password(path)
        else:
            passwords[user] = secrets.token_urlsafe(PASSWORD_BYTES)
            _write_private(path, passwords[user] + "\n")
        files[user] = path
        _write_private(d / f"{user}{CLIENT_CONFIG_SUFFIX}", client_config_json5(user, passwords[user]))
    dictionary = d / DICTIONARY_FILE
    _write_private(dictionary, _dictionary_text(passwords))
    return Credentials(directory=d, dictionary_file=dictionary, users=files)


def load_credentials(directory: str | os.PathLike[str]) -> Credentials:
    """The credentials already in `directory` (every `<user>.password` and the dictionary).

    Raises:
        CredentialError: The dictionary is missing or a file is not private.
    """
    d = Path(directory)
    dictionary = d / DICTIONARY_FILE
    check_private(dictionary)
    users = {p.name.removesuffix(PASSWORD_SUFFIX): p for p in sorted(d.glob(f"*{PASSWORD_SUFFIX}"))}
    for path in users.values():
        check_private(path)
    return Credentials(directory=d, dictionary_file=dictionary, users=users)


# -- ACL ------------------------------------------------------------------------

JsonObject = dict[str, object]


def _rule(rule_id: str, flow: str, messages: Sequence[str], key_exprs: Sequence[str]) -> JsonObject:
    return dict(id=rule_id, permission="allow", flows=[flow], messages=list(messages), key_exprs=list(key_exprs))


def robot_rules(run: str, robot: int) -> list[JsonObject]:
    """The ACL rules of robot `robot`'s user: exactly what an agent does, nothing more.

    Ingress (from the agent): put on its own pose key (its answers) and event key; its own
    liveliness token; subscribe to its own contact key and the world's events; watch the
    world's token; query the world's RunInfo. Egress (to the agent): what those bring back.

    Robot-to-robot messages (``[comms]``) need no rule: its outbox is its own `pose` (the
    answer's broadcast), its inbox its own `contact`; another's `pose` would defeat the range.
    """
    rid = f"robot{robot}"
    return [
        _rule(
            f"{rid}-put",
            "ingress",
            ["put"],
            [keys.pose(run, robot), keys.robot_event(run, robot)],
        ),
        _rule(f"{rid}-token", "ingress", ["liveliness_token"], [keys.alive_robot(run, robot)]),
        _rule(
            f"{rid}-sub",
            "ingress",
            ["declare_subscriber"],
            [keys.contact(run, robot), keys.world_event(run), keys.world_end(run)],
        ),
        _rule(f"{rid}-watch", "ingress", ["declare_liveliness_subscriber"], [keys.alive_world(run)]),
        _rule(f"{rid}-query", "ingress", ["query"], [keys.run_info(run)]),
        # Writer-side filtering: a client publisher sends only while it knows of a matching
        # subscriber, so the run's subscriptions (the world's `robot/*/pose`, the recorder's
        # `**`, ...) must be declared to the robot. It learns that they exist, nothing more.
        _rule(f"{rid}-see-subs", "egress", ["declare_subscriber"], [keys.everything(run)]),
        _rule(f"{rid}-recv", "egress", ["put"], [keys.contact(run, robot), keys.world_event(run), keys.world_end(run)]),
        _rule(f"{rid}-recv-token", "egress", ["liveliness_token"], [keys.alive_world(run)]),
        _rule(f"{rid}-recv-reply", "egress", ["reply"], [keys.run_info(run)]),
    ]


def observer_rules(run: str, user: str) -> list[JsonObject]:
    """The ACL rules of an observer (the recorder, the viewer): listen to everything of the run.

    Ingress: subscribe to, watch and query `pvfh/<run>/**`. Egress: every put,
    token and reply of the run. The recorder (the orchestrator) also declares
    its token `alive/recorder`, which the world waits for, and puts its events
    (`robot_exited` drops a robot at once), seeing the world's subscription to
    them (a publisher sends only to those it knows). The viewer sends nothing,
    so its password may go to a viewing machine.
    """
    everything, ev = keys.everything(run), [keys.orchestrator_event(run)]
    own_token = f"{keys.ROOT}/{keys.check_run_id(run)}/alive/{check_user(user)}"
    says = [_rule(f"{user}-token", "ingress", ["liveliness_token"], [own_token])]
    says += [_rule(f"{user}-put", "ingress", ["put"], ev), _rule(f"{user}-subs", "egress", ["declare_subscriber"], ev)]
    return [
        _rule(f"{user}-sub", "ingress", ["declare_subscriber", "declare_liveliness_subscriber"], [everything]),
        _rule(f"{user}-query", "ingress", ["query", "liveliness_query"], [everything]),
        _rule(f"{user}-recv", "egress", ["put", "liveliness_token", "reply"], [everything]),
        *(says if user == RECORDER_USER else []),
    ]


ROUTER_MESSAGES: tuple[str, ...] = ("put", "delete", "declare_subscriber", "declare_queryable", "query", "reply")
ROUTER_MESSAGES += ("liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""Everything a mesh router forwards for the robots, the world and the observers behind it."""


def router_rules(run: str, user: str) -> list[JsonObject]:
    """The ACL rules of a mesh router's user: every message of the run, both ways.

    A router carries what its own ACL let its clients say (each robot's rights
    are checked at the router it reaches), and what they may hear.
    """
    everything = [keys.everything(run)]
    return [
        _rule(f"{user}-in", "ingress", ROUTER_MESSAGES, everything),
        _rule(f"{user}-out", "egress", ROUTER_MESSAGES, everything),
    ]


WORLD_ROUTER = "world"
"""The name the world's embedded router has among a mesh's routers (for its Zenoh id)."""


def router_zid(run: str, name: str) -> str:
    """The Zenoh id of mesh router `name` in a secure run (the world's embedded one is `WORLD_ROUTER`).

    Zenoh's user/password authentication goes one way, from the side that opens a link
    to the side that accepts it: a router that connected to another has no user name
    for it. Routers of a secure mesh therefore also know each other by these ids, fixed
    by the run and the router's name, and each one's ACL lets them carry the run.
    """
    digest = hashlib.sha256(f"{keys.ROOT}/{keys.check_run_id(run)}/router/{name}".encode()).hexdigest()
    return "1" + digest[1:32]  # a leading nonzero digit: Zenoh prints (and matches) ids without leading zeros


def dictionary_users(path: str | os.PathLike[str]) -> list[str]:
    """The user names of a `user:password` dictionary file (checked to be private; CredentialError if not UTF-8)."""
    p = Path(path)
    check_private(p)
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CredentialError(f"{p}: not UTF-8 text (byte {exc.start}); a dictionary is user:password lines") from None
    return [line.split(":", 1)[0] for line in text.splitlines() if ":" in line]


def access_control(
    run: str,
    robots: Iterable[int],
    *,
    observers: Sequence[str] = OBSERVERS,
    routers: Sequence[str] = (),
) -> JsonObject:
    """The router's `access_control` section: default deny, one policy per user.

    Args:
        run: The run id.
        robots: The run's robot ids (user `robot<id>` each).
        observers: Users allowed to listen to the whole run (the recorder and the viewer).
        routers: Mesh routers' users (`router-<name>`), which carry the whole run both ways.

    Returns:
        The JSON object (enabled, default_permission, rules, subjects, policies).
    """
    rules: list[JsonObject] = []
    subjects: list[JsonObject] = []
    policies: list[JsonObject] = []

    def add(user: str, user_rules: list[JsonObject]) -> None:
        rules.extend(user_rules)
        subjects.append({"id": f"{user}-subject", "usernames": [user]})
        policies.append(
            {"id": f"{user}-policy", "rules": [r["id"] for r in user_rules], "subjects": [f"{user}-subject"]}
        )

    keys.check_run_id(run)
    for robot in sorted(set(robots)):
        add(robot_user(robot), robot_rules(run, robot))
    for user in observers:
        add(check_user(user), observer_rules(run, user))
    for user in routers:
        add(check_user(user), router_rules(run, user))
    if routers:  # the same routers by their ids, for the links they did not open (see `router_zid`)
        names = [WORLD_ROUTER, *(u.removeprefix(ROUTER_USER_PREFIX) for u in routers)]
        rules.extend(router_rules(run, "mesh"))
        subjects.append({"id": "mesh-subject", "zids": [router_zid(run, n) for n in names]})
        policies.append({"id": "mesh-policy", "rules": ["mesh-in", "mesh-out"], "subjects": ["mesh-subject"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# -- configs ----------------------------------------------------------------------


def router_security_config(
    run: str,
    robots: Iterable[int],
    credentials_dictionary_path: str | os.PathLike[str],
) -> dict[str, str]:
    """The world router's security settings, as `zenoh_config(extra_json5=...)` takes them.

    Args:
        run: The run id.
        robots: The run's robot ids.
        credentials_dictionary_path: The `user:password` dictionary (checked to be 0600).

    Every mesh router in the dictionary (a user `router-<name>`, `pvfh-router
    --secure`) may carry the whole run: the same call gives every router of a
    mesh the same ACL, so a robot's rights do not depend on the router it reaches.

    Returns:
        Config path -> JSON5 value: `transport/auth/usrpwd/dictionary_file` and `access_control`.

    Raises:
        CredentialError: The dictionary is missing or readable by others.
    """
    path = Path(credentials_dictionary_path).resolve()
    routers = [u for u in dictionary_users(path) if u.startswith(ROUTER_USER_PREFIX)]
    settings = {
        "transport/auth/usrpwd/dictionary_file": json.dumps(str(path)),
        "access_control": json.dumps(access_control(run, robots, routers=routers)),
    }
    if routers:  # a mesh: this (the world's) router has its fixed id; `pvfh-router` replaces it by its own
        settings["id"] = json.dumps(router_zid(run, WORLD_ROUTER))
    return settings


def client_security_config(user: str, password_file: str | os.PathLike[str]) -> dict[str, str]:
    """A client's credentials, as `zenoh_config(extra_json5=...)` takes them.

    Args:
        user: The user name (e.g. `robot_user(3)` or RECORDER_USER).
        password_file: The user's password file (checked to be 0600).

    Returns:
        Config path -> JSON5 value: `transport/auth/usrpwd/user` and `.../password`.

    Raises:
        CredentialError: The password file is missing, not private or malformed.
    """
    return {
        "transport/auth/usrpwd/user": json.dumps(check_user(user)),
        "transport/auth/usrpwd/password": json.dumps(read_password(password_file)),
    }


def client_config_json5(user: str, password: str) -> str:
    """A whole client Zenoh config file (JSON5) holding only `user`'s credentials (for `--config`)."""
    return (
        "// Zenoh client credentials for a pvfh-swarm secure run. Keep this file mode 0600.\n"
        + json.dumps({"transport": {"auth": {"usrpwd": {"user": check_user(user), "password": password}}}}, indent=2)
        + "\n"
    )


def settings_json5(settings: Mapping[str, str]) -> str:
    """Render `extra_json5`-style settings (path -> a JSON value, as made here) as one JSON5 config document."""
    doc: JsonObject = {}
    for path, value in settings.items():
        node = doc
        parts = path.split("/")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ValueError(f"config path {path!r} crosses a value")
            node = child
        node[parts[-1]] = json.loads(value)
    return json.dumps(doc, indent=2) + "\n"
