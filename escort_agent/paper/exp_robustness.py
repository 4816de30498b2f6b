"""Robustness without retraining (the paper's Fig. 4 a-b) and our calibrated parameter σ.

* ``fluctuation``: white-noise fluctuation in the obstacles' social force, 3 DRL escorts at 50
  obstacles, success as a ratio to no fluctuation. The paper's std (0 ... 2) is converted to our
  unit (docs/model.md, "Fluctuation unit"): ``obstacles.fluctuation_std = std * sqrt(world.dt)``.
* ``transform``: the payload radius oscillating 1.5 <-> 2.5 m at f Hz, same ratio.
* ``sigma``: ``obstacles.potential_range`` 0.3 ... 1.5 m for 5 static and 3 DRL escorts.
"""

from __future__ import annotations

from pathlib import Path

from .exp_density import missing_note, point
from .experiment import Context, Experiment, Settings
from .models import FLUCT_2, FLUCT_KEY, ROBUST, TRANSFORM_1HZ, TRANSFORMED, paper_to_ours
from .rows import rate, rate_ratio, row

ROBUST_LABEL = "3 DRL escorts trained under std 2.0 (`robust`)"
TRANSFORMED_LABEL = "3 DRL escorts trained under the 1 Hz transform (`transformed`)"


class Fluctuation(Experiment):
    name = "fluctuation"
    title = "Social-force fluctuation, no retraining (Fig. 4a)"
    paper = ("3 DRL escorts trained without fluctuation, 50 obstacles: with fluctuation std 2.0 the escorts "
             "defend the payload 93% as often as without.")
    method = ("Success at each std as a ratio to std 0 (Katz interval). The paper's std is converted to our "
              "unit, `obstacles.fluctuation_std = std * sqrt(0.2 s)` (docs/model.md). Diagnostics at the "
              "paper's 2.0: the same ratio for 5 static escorts and for the privileged interceptor (it sees "
              "the true obstacle velocities every step, so its loss is the physics', not a learned policy's), "
              "the policy with 2.0 read literally in our unit, and the policy trained under std 2.0 (`robust`: "
              "the standard policy after a DAgger of the interceptor under fluctuation).")

    def levels(self, s: Settings) -> tuple[float, ...]:
        return (0.0, 2.0) if s.quick else (0.0, 0.5, 1.0, 1.5, 2.0)

    def _pts(self, s: Settings):
        main = {lv: point("drl3", 3, 50, s, **{FLUCT_KEY: paper_to_ours(lv)}) for lv in self.levels(s)}
        diag = {
            "5 static escorts": (point("static", 5, 50, s, **{FLUCT_KEY: 0.0}),
                                 point("static", 5, 50, s, **FLUCT_2)),
            "3-escort interceptor (privileged)": (point("interceptor", 3, 50, s, **{FLUCT_KEY: 0.0}),
                                                  point("interceptor", 3, 50, s, **FLUCT_2)),
            "3 DRL escorts, std 2.0 in our unit": (main[0.0], point("drl3", 3, 50, s, **{FLUCT_KEY: 2.0})),
            ROBUST_LABEL: (point(ROBUST, 3, 50, s, **{FLUCT_KEY: 0.0}),
                           point(ROBUST, 3, 50, s, **FLUCT_2)),
        }
        return main, diag

    def tasks(self, s: Settings) -> list:
        main, diag = self._pts(s)
        return list(main.values()) + [p for pair in diag.values() for p in pair]

    def analyse(self, s: Settings, ctx: Context) -> dict:
        main, diag = self._pts(s)
        base = ctx.result(main[0.0])
        series = []
        for lv, p in main.items():
            res = ctx.result(p)
            if res and base:
                r, lo, hi = rate_ratio(res, base)
                sr = rate(res)
                series.append({"std_paper": lv, "std_ours": paper_to_ours(lv), "ratio": r, "ratio_ci": [lo, hi],
                               "success": sr[0], "success_ci": [sr[1], sr[2]]})
        top = max(self.levels(s))
        claim = f"3 DRL escorts, std {top}: success ratio to std 0"
        res = ctx.result(main[top])
        rows = [row(claim, "0.93", 0.93, "x", *rate_ratio(res, base)) if res and base
                else row(claim, "0.93", 0.93, "x", None, None, None, note=missing_note(ctx, main[top]))]
        for label, (p0, p1) in diag.items():
            a, b = ctx.result(p1), ctx.result(p0)
            rows.append(row(f"diagnostic: {label}, success ratio", "–", None, "x", *rate_ratio(a, b))
                        if a and b else row(label, "–", None, "x", None, None, None, note=missing_note(ctx, p0, p1)))
        notes = [f"Unit: the paper's std σ_p is run as `obstacles.fluctuation_std` = σ_p·√0.2 s "
                 f"({', '.join(f'{lv:g} -> {paper_to_ours(lv):.3f}' for lv in self.levels(s))}); docs/model.md, "
                 f"\"Fluctuation unit\"."]
        a, b = ctx.result(diag["3-escort interceptor (privileged)"][1]), ctx.result(diag["3-escort interceptor (privileged)"][0])
        if a and b:
            ri = rate_ratio(a, b)[0]
            notes.append(f"Measured: the privileged interceptor, which reads the true obstacle velocities every step "
                         f"and was never trained, keeps {ri:.2f} of its success under the same fluctuation"
                         + (" -- less than the paper's 0.93 for its learned escorts, so the loss comes with our "
                            "perturbed crowd itself (faster, less predictable obstacles) rather than from the "
                            "learned policy alone." if ri < 0.93 else "."))
        rob = ctx.result(diag[ROBUST_LABEL][1])
        top_res = ctx.result(main[top])
        if rob and top_res and base:
            sr, sb, st = rate(rob), rate(base), rate(top_res)
            notes.append(f"Measured (trained without fluctuation as the reason): the standard policy after a DAgger of "
                         f"the interceptor under std 2.0 (`robust`, models/README.md) succeeds {100 * sr[0]:.0f}% at std 2.0, "
                         f"against {100 * st[0]:.0f}% for the standard policy there and {100 * sb[0]:.0f}% for the "
                         f"standard policy without fluctuation.")
        if top_res and base:
            o0, o1 = base["summary"]["outcomes"], top_res["summary"]["outcomes"]
            n0, n1 = base["summary"]["episodes"], top_res["summary"]["episodes"]
            notes.append(f"Outcomes at std 0 / {top}: escort-obstacle collisions {100 * o0['escort_obstacle'] / n0:.0f}% / "
                         f"{100 * o1['escort_obstacle'] / n1:.0f}%, payload-obstacle {100 * o0['payload_obstacle'] / n0:.0f}% / "
                         f"{100 * o1['payload_obstacle'] / n1:.0f}%.")
        return {"rows": rows, "series": series, "notes": notes}

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        from .figures import ratio_figure

        return ratio_figure(entry["series"], "std_paper", "fluctuation std (paper's unit)",
                            "Social-force fluctuation (3 DRL escorts, 50 obstacles)", 0.93, 2.0,
                            out_dir / "fluctuation.png")


class Transform(Experiment):
    name = "transform"
    title = "Payload transformation, no retraining (Fig. 4b)"
    paper = ("Payload radius 1.5 <-> 2.5 m (0.5 Hz: 1.5 -> 2.5 m in 2 s), 3 DRL escorts, 50 obstacles: a linear "
             "loss in success; at 1 Hz still more than 50% as successful as with a constant payload.")
    method = ("`payload.transform=true`, `payload.transform_freq=f`; success as a ratio to no transform (Katz). "
              "Diagnostics at 1 Hz: the same ratio for the privileged interceptor, and for the policy trained under "
              "the 1 Hz transform (`transformed`: the standard policy after a DAgger of the interceptor under it).")

    def freqs(self, s: Settings) -> tuple[float, ...]:
        return (1.0,) if s.quick else (0.25, 0.5, 0.75, 1.0)

    def _pts(self, s: Settings):
        base = point("drl3", 3, 50, s)
        return base, {f: point("drl3", 3, 50, s, **{**TRANSFORM_1HZ, "payload.transform_freq": f})
                      for f in self.freqs(s)}

    def _diag(self, s: Settings) -> dict:
        """Without and with the 1 Hz transform: the privileged interceptor (never trained on anything) and
        the standard policy after a DAgger under the 1 Hz transform (`transformed`)."""
        return {"3-escort interceptor (privileged)": (point("interceptor", 3, 50, s),
                                                      point("interceptor", 3, 50, s, **TRANSFORM_1HZ)),
                TRANSFORMED_LABEL: (point(TRANSFORMED, 3, 50, s), point(TRANSFORMED, 3, 50, s, **TRANSFORM_1HZ))}

    def tasks(self, s: Settings) -> list:
        base, pts = self._pts(s)
        return [base] + list(pts.values()) + [p for pair in self._diag(s).values() for p in pair]

    def analyse(self, s: Settings, ctx: Context) -> dict:
        base_p, pts = self._pts(s)
        base = ctx.result(base_p)
        series = [{"freq": 0.0, "ratio": 1.0, "ratio_ci": [1.0, 1.0]}] if base else []
        for f, p in pts.items():
            res = ctx.result(p)
            if res and base:
                r, lo, hi = rate_ratio(res, base)
                series.append({"freq": f, "ratio": r, "ratio_ci": [lo, hi], "success": rate(res)[0]})
        res = ctx.result(pts[1.0])
        claim = "3 DRL escorts, 1 Hz: success ratio to no transform"
        rows = [row(claim, "> 0.5", 0.5, "x", *rate_ratio(res, base), kind="above") if res and base
                else row(claim, "> 0.5", 0.5, "x", None, None, None, note=missing_note(ctx, pts[1.0]))]
        diag = self._diag(s)
        for label, (p0, p1) in diag.items():
            a, b = ctx.result(p1), ctx.result(p0)
            rows.append(row(f"diagnostic: {label}, 1 Hz: success ratio", "–", None, "x", *rate_ratio(a, b))
                        if a and b else row(f"diagnostic: {label}", "–", None, "x", None, None, None,
                                            note=missing_note(ctx, p0, p1)))
        notes = []
        if res and base:
            o0, o1 = base["summary"]["outcomes"], res["summary"]["outcomes"]
            n0, n1 = base["summary"]["episodes"], res["summary"]["episodes"]
            pc = (lambda o, n, k: f"{100 * o[k] / n:.0f}%")
            notes.append("Outcomes without / with the 1 Hz transform: "
                         + ", ".join(f"{k.replace('_', '-')} {pc(o0, n0, k)} / {pc(o1, n1, k)}"
                                     for k in ("escort_obstacle", "payload_obstacle", "payload_escort")) + ".")
        i0, i1 = (ctx.result(p) for p in diag["3-escort interceptor (privileged)"])
        if i0 and i1 and res and base:
            ri, rp = rate_ratio(i1, i0)[0], rate_ratio(res, base)[0]
            notes.append(f"Measured: the privileged interceptor, whose keep-out distances assume a 1.5 m payload and "
                         f"which was never trained, keeps {ri:.2f} of its success at 1 Hz against the policy's {rp:.2f}"
                         + (": the growing payload costs less with ground truth than through the learned LiDAR "
                            "policy." if ri > rp else "."))
        t1 = ctx.result(diag[TRANSFORMED_LABEL][1])
        if t1 and res and base:
            st, sr, sb = rate(t1), rate(res), rate(base)
            text = (f"Measured (trained with a constant payload as the reason): the standard policy after a DAgger "
                    f"of the interceptor under the 1 Hz transform (`transformed`, models/README.md) succeeds "
                    f"{100 * st[0]:.0f}% at 1 Hz, against {100 * sr[0]:.0f}% for the standard policy there and "
                    f"{100 * sb[0]:.0f}% for the standard policy without the transform")
            if i1 and rate(i1)[1] > st[2]:
                text += (f"; its teacher scores {100 * rate(i1)[0]:.0f}% there, so training with a constant payload "
                         f"explains only a small part of the gap: trained under the transform, the LiDAR student "
                         f"still fails where its privileged teacher does not (docs/training.md, \"Imitation under "
                         f"the payload transform\")")
            notes.append(text + ".")
        return {"rows": rows, "series": series, "notes": notes}

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        from .figures import ratio_figure

        return ratio_figure(entry["series"], "freq", "transform frequency (Hz)",
                            "Payload transformation (3 DRL escorts, 50 obstacles)", 0.5, 1.0,
                            out_dir / "transform.png", claim_is_floor=True)


class Sigma(Experiment):
    name = "sigma"
    title = "Range σ of the social-force potential (our calibrated parameter)"
    paper = ("The paper gives the potential's amplitude (7.8 m²/s²) and a 5 m influence radius but no range σ; "
             "we use σ = 1.0 m (HM95: 0.3 m), docs/model.md.")
    method = ("`obstacles.potential_range` for 5 static and 3 DRL escorts at 50 obstacles; the DRL policy was "
              "trained at σ = 1.0 and is not retrained.")

    def sigmas(self, s: Settings) -> tuple[float, ...]:
        return (0.3, 1.0) if s.quick else (0.3, 0.5, 0.7, 1.0, 1.5)

    def _pts(self, s: Settings):
        return {(c, sg): point(c, k, 50, s, **{"obstacles.potential_range": sg})
                for c, k in (("static", 5), ("drl3", 3)) for sg in self.sigmas(s)}

    def tasks(self, s: Settings) -> list:
        return list(self._pts(s).values())

    def analyse(self, s: Settings, ctx: Context) -> dict:
        rows, series = [], {}
        for (c, sg), p in self._pts(s).items():
            res = ctx.result(p)
            label = "5 static escorts" if c == "static" else "3 DRL escorts"
            if res is None:
                rows.append(row(f"{label}, σ = {sg} m: success", "–", None, "rate", None, None, None,
                                note=missing_note(ctx, p)))
                continue
            sr = rate(res)
            rows.append(row(f"{label}, σ = {sg} m: success", "–", None, "rate", *sr,
                            note=f"breach time {res['summary']['breach_time_mean']:.1f}%"))
            series.setdefault(label, []).append({"sigma": sg, "success": sr[0], "success_ci": [sr[1], sr[2]],
                                                 "breach": res["summary"]["breach_time_mean"]})
        return {"rows": rows, "series": series}

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        from .figures import sigma_figure

        return sigma_figure(entry["series"], out_dir / "sigma.png")
