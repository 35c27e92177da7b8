"""The sealed populations (pipeline.prediction): a protocol's `[confirmation]` seed, and every
built-in protocol's, whose people `replicate --confirm` alone draws. `check_unsealed` is the one
check every command that chooses a population seed makes before it draws anyone;
`confirmatory_settings` what a confirmation changes of its protocol by design (here, below both
the pipeline that writes it and the runner's deviations report that reads it)."""

from __future__ import annotations

import functools

from commplan_study.errors import BadInput


@functools.cache
def builtin_sealed() -> dict[int, str]:
    """{confirmation seed: protocol name} of the built-in protocols that state one (a protocol of
    the user's own with another population may not draw their people either: its seed would be
    theirs if its population were)."""
    from commplan_study.design.protocol import BUILTIN, builtin_path, load_protocol

    out = {}
    for name in BUILTIN:
        # the shipped file, even where a folder of that name is in the working directory
        c = load_protocol(builtin_path(name)).settings.confirmation
        if c is not None:
            out.setdefault(c.seed, name)
    return out


def check_unsealed(protocol, seed: int, field: str) -> None:
    """BadInput if `seed` is a sealed confirmation seed (the protocol's own, or a built-in
    protocol's), whose people are drawn by `replicate --confirm` alone. `protocol` may be None
    (a command that takes none, e.g. `demos`)."""
    c = None if protocol is None else protocol.settings.confirmation
    owner = protocol.study.name if c is not None and int(seed) == c.seed else None
    owner = owner or builtin_sealed().get(int(seed))
    if owner is not None:
        raise BadInput(
            f"{seed} is {owner}'s sealed confirmation seed: its people are drawn only by "
            "`replicate --confirm`, once, after `prereg --predict`",
            field=field,
        )


def confirmatory_settings(protocol) -> dict[str, object]:
    """The settings (dotted field: value) in which the confirmatory study of `protocol` differs
    from it by design, and in nothing else (`replicate --confirm` writes its protocol from
    these; `analyze --prereg` lists them as planned, not as deviations): its people the sealed
    `[confirmation]` seed's, as many as `[confirmation] participants` (else the study's), named
    NAME-confirmation, `confirmation.of` the sha256 of `protocol`. None without a
    `[confirmation]`."""
    c = protocol.settings.confirmation
    if c is None:
        return {}
    return {
        "study.name": f"{protocol.study.name}-confirmation",
        "study.seed": c.seed,
        "study.participants": c.participants or protocol.study.participants,
        "confirmation.of": protocol.sha256,
    }
