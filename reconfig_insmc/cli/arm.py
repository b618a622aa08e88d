"""
The verbs that describe without running: validate, urdf, controllers.

``validate`` checks an arm description, ``urdf`` prints the arm's URDF, and ``controllers`` lists
the installed laws and their parameters.
"""

from __future__ import annotations

import sys

from reconfig_insmc.cli.common import UserError, load


def cmd_validate(args) -> int:
    """Run ``validate``: load the arm description, print its modules."""
    cfg = load(args.config)
    print(
        f"{cfg.path}: configuration {cfg.name}, {cfg.n} modules "
        f"({', '.join(m.name + ':' + m.type_name for m in cfg.modules)}): ok"
    )
    return 0


def cmd_urdf(args) -> int:
    """Run ``urdf``: print the arm's URDF."""
    from reconfig_insmc.core.urdf import urdf_from_config  # numpy: not for --help

    sys.stdout.write(urdf_from_config(load(args.config)))
    return 0


def cmd_controllers(args) -> int:
    """Run ``controllers``: the installed laws, or (``--markdown``) docs/parameters.md's table."""
    # the registry reads the entry points and imports numpy: not for --help
    from reconfig_insmc.core.law import parameter_table
    from reconfig_insmc.core.registry import RegistryError, distribution, law_class, law_names

    try:
        names = law_names()
        classes = {n: law_class(n) for n in names}
    except RegistryError as exc:
        raise UserError(str(exc)) from None
    if args.markdown:
        print(parameter_table(classes), end="")
        return 0
    for n, cls in classes.items():
        doc = (cls.__doc__ or "").strip().splitlines()
        print(f"{n}  ({cls.__module__}.{cls.__name__}, from {distribution(n)})")
        if doc:
            print(f"    {doc[0]}")
        for prm in cls.PARAMETERS:
            print(
                f"    {n}.{prm.name} [{prm.unit}] default {_shown(prm.default)}, "
                f"{prm.bounds_text()}: {prm.description}"
            )
    return 0


def _shown(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return v if isinstance(v, str) else f"{v:g}"


def add_controllers(ct) -> None:
    """Declare the arguments of ``controllers``."""
    ct.add_argument("--markdown", action="store_true", help="the table of docs/parameters.md")
    ct.set_defaults(func=cmd_controllers)


def add_validate(v) -> None:
    """Declare the arguments of ``validate``."""
    v.add_argument("--config", required=True)
    v.set_defaults(func=cmd_validate)


def add_urdf(ud) -> None:
    """Declare the arguments of ``urdf``."""
    ud.add_argument("--config", required=True, help="a, b, c3 or the path of an arm description")
    ud.set_defaults(func=cmd_urdf)
