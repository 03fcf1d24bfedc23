"""policy: the MLP navigator; each registration in, a proposed action out on ``policy/action``."""

from __future__ import annotations

import sys

import numpy as np

from topnav.bus import Inbox
from topnav.runtime import operator_context

PARAMS = {"model": "models/navigator.npz"}


def main(argv: list[str] | None = None) -> int:
    from topnav.policy import NavigatorModel

    with operator_context("policy", PARAMS, argv) as ctx:
        model = NavigatorModel.load(ctx.params["model"])
        regs = Inbox(ctx.session, ctx.key("perception/registration"), "topnav.Registration", keep=2)
        ctx.ready()
        done = -1
        while not ctx.stop.is_set():
            reg = regs.wait_next(done, timeout=0.2)
            if reg is None:
                continue
            done = reg["seq"]
            x = np.concatenate([reg["t"], reg["q"], [reg["rmse"]]])
            action, probs = model.predict(x)
            ctx.publish("policy/action", "topnav.PolicyAction", seq=done, action=action,
                        probs=np.asarray(probs, np.float32), classes=list(model.classes))
        regs.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
