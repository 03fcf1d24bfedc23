"""policy: the MLP navigator; each registration in, a proposed action out on ``policy/action``."""

from __future__ import annotations

import sys

import numpy as np

from topnav.transport.bus import POLICY_KEY, REGISTRATION_KEY
from topnav.transport.runtime import SetupError, operator_context

PARAMS = {"model": "models/navigator.npz"}


def main(argv: list[str] | None = None) -> int:
    from topnav.navigation.policy import ModelFileError, PolicyMLP
    from topnav.perception.registration import RelativePose

    with operator_context("policy", PARAMS, argv) as ctx:
        try:
            model = PolicyMLP.load(ctx.params["model"])
        except (ModelFileError, OSError) as exc:
            raise SetupError(f"policy: {exc}") from None
        regs = ctx.inbox(REGISTRATION_KEY, "topnav.Registration", keep=2)
        ctx.ready()
        for reg in ctx.each(regs):
            seq = reg["seq"]
            if reg["ok"]:
                action, probs = model.predict(RelativePose.from_tq(reg["t"], reg["q"], reg["rmse"]))
            else:  # a failed registration's pose is no input for the MLP
                action, probs = None, np.zeros(len(model.classes))
            ctx.publish(POLICY_KEY, "topnav.PolicyAction", seq=seq, answers=reg, action=action,
                        probs=np.asarray(probs, np.float32), classes=list(model.classes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
