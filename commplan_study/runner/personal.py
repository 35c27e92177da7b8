"""A personalised study's robot models (`[robot] personalise = "probe"` or "probe+online"): her
record, made once from her completed probe (the training trial's log) and kept in the manifest's
`personal` table, so every later trial of hers plans with the same model (the domain makes it:
`Domain.probe_record`; the kitchen's is domains.kitchen.learning.personalise's). ("online" needs no record:
everyone's robot starts from the same prior over the types.)"""

from __future__ import annotations

import json

from commplan_study.assembly import assemble
from commplan_study.errors import BadInput
from commplan_study.log import read_trial
from commplan_study.vocabulary import PROBED


def personalised(study) -> bool:
    return study.protocol.settings.robot.personalise in PROBED


def record_for(study, participant: str) -> dict | None:
    """Her robot model's record: the stored one, else made now from her completed probe (and
    stored); None while her probe has not completed."""
    m = study.manifest
    stored = m.personal(participant)
    if stored is not None:
        return stored
    probe = [
        r
        for r in m.rows().values()
        if r["participant"] == participant and r["training"] and r["status"] == "completed"
    ]
    if not probe:
        return None
    row = probe[0]
    proto = study.protocol
    log = read_trial(study.root / row["log_path"])
    record = proto.domain.probe_record(
        proto,
        assemble(proto).task,
        log.records,
        probe_log=row["log_path"],
        probe_log_sha256=row["sha256"],
    )
    m.store_personal(participant, record, row["log_path"], row["sha256"])
    return m.personal(participant)


def job_record(study, t) -> str | None:
    """What a TrialJob carries for trial `t` of a personalised study (her record as JSON), None
    for the probe itself and in a study that is not personalised; BadInput if her probe has not
    completed (her robot cannot be made yet)."""
    if not personalised(study) or t.training:
        return None
    record = record_for(study, t.participant)
    if record is None:
        raise BadInput(
            f"{t.participant} {t.log_name}: her robot is made from her probe (the training "
            "trial), which has not completed; run it first"
        )
    return json.dumps(record, sort_keys=True)
