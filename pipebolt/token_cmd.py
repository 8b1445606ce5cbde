"""`pipebolt token add|list|revoke`: the named API tokens of a data directory (tokens.json).

    pipebolt token add alice --role operator     # prints the token once, as the last line
    pipebolt token list                          # names, roles, creation times
    pipebolt token revoke alice                  # a running server refuses it at once

A running server re-reads the file when it changes; no restart is needed.
"""

from __future__ import annotations

import logging
from pathlib import Path

from controller.errors import ConfigError

from .tokens_file import Role, TokensFile, TokensFileError, make_entry, new_token, role_names

log = logging.getLogger("pipebolt.token")


def register(sub) -> None:
    p = sub.add_parser("token", help="manage the API tokens and their roles (tokens.json)")
    verbs = p.add_subparsers(dest="verb", required=True, metavar="add|list|revoke")
    add = verbs.add_parser("add", help="create a token; prints it once, as the last line")
    add.add_argument("name", help="who uses it, e.g. alice or surface-station-1")
    add.add_argument("--role", required=True, help=f"one of: {role_names()}")
    verbs.add_parser("list", help="names, roles and creation times (never the tokens)")
    revoke = verbs.add_parser("revoke", help="delete a token; servers refuse it at once")
    revoke.add_argument("name")
    for v in verbs.choices.values():
        v.add_argument(
            "--data-dir", type=Path, default=Path("var"), help="where tokens.json is (serve's)"
        )
        v.set_defaults(func=run)


def run(args) -> int:
    tokens = TokensFile.in_dir(args.data_dir)
    try:
        return {"add": _add, "list": _list, "revoke": _revoke}[args.verb](tokens, args)
    except ConfigError as exc:  # TokensFileError too: the file names itself
        log.error("%s", exc)
        return 2


def _add(tokens: TokensFile, args) -> int:
    role = Role.parse(args.role)
    token = new_token()
    entry = make_entry(args.name, role, token)  # checks the name
    with tokens.editing() as entries:
        if any(e.name == entry.name for e in entries):
            raise ConfigError(
                f"token {entry.name!r} already exists in {tokens.path}; revoke it first "
                f"(pipebolt token revoke {entry.name})",
                "name",
            )
        entries.append(entry)
    print(f"added token {entry.name!r} with role {role.label} to {tokens.path}")
    print("the token is shown only this once; give it to its user now:")
    print(token)
    return 0


def _list(tokens: TokensFile, args) -> int:
    entries = tokens.load()
    if not entries:
        print(f"no tokens in {tokens.path} (add one: pipebolt token add NAME --role ROLE)")
        return 0
    width = max(len("name"), *(len(e.name) for e in entries))
    print(f"{'name':<{width}}  {'role':<8}  created")
    for e in entries:
        print(f"{e.name:<{width}}  {e.role.label:<8}  {e.created}")
    return 0


def _revoke(tokens: TokensFile, args) -> int:
    with tokens.editing() as entries:
        names = [e.name for e in entries]
        if args.name not in names:
            known = ", ".join(names) or "none"
            raise TokensFileError(f"{tokens.path}: no token named {args.name!r}: tokens: {known}")
        entries[:] = [e for e in entries if e.name != args.name]
    print(f"revoked token {args.name!r} ({tokens.path}); running servers refuse it now")
    return 0
