"""Where the paper's claims hold: the map over noise bound and band, its summary sentence, and the band curves."""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorless_ctrl.study.claims import BAND_CLAIMS, MIN_TIMED_S, outcomes, verdict_of, verdicts
from sensorless_ctrl.study.config import StudyConfig, draw_conditions, noise_of, pairs
from sensorless_ctrl.study.paper import CLAIMS, PATHS
from sensorless_ctrl.study.runner import Runner

__all__ = [
    "band_curves",
    "closest_cell",
    "region_map",
    "region_sentence",
]


# ------------------------------------------------- where the claims hold
def region_cases(calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig) -> list[dict[str, Any]]:
    """The runs of :func:`region_map`: condition pairs at each noise bound of the map."""
    point = ident["identified"]
    scale_range = tuple(point["offset_scale_range"])
    cases = []
    for noise in config.region_noise:
        conds = [
            {**c, "noise_amplitude": float(noise)}
            for c in draw_conditions(config, config.n_region, 41, scale_range=scale_range)
        ]
        cases += pairs(f"region:noise={noise:g}", conds, calibration, config.duration_s)
    return cases


def region_map(
    runner: Runner, calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig, base_noise: float
) -> dict[str, Any]:
    """Per noise bound × band and path: each claim's verdict and all the paper's claims together."""
    records = runner.run("region map", region_cases(calibration, ident, config))
    cells = []
    for noise in config.region_noise:
        recs = [r for r in records if r["group"] == f"region:noise={noise:g}"]
        for band in config.region_bands:
            for v in verdicts(recs, band, noise_of(base_noise), together=True):
                cells.append(
                    {
                        "noise_rad": float(noise),
                        **{
                            k: v[k]
                            for k in ("band_rad", "path", "claim", "fraction", "ci_low", "ci_high", "n", "verdict")
                        },
                    }
                )
    return {
        "noise_rad": list(config.region_noise),
        "bands_rad": list(config.region_bands),
        "offset_scale_range": list(ident["identified"]["offset_scale_range"]),
        "cells": cells,
        "summary": region_sentence(cells),
        "closest": closest_cell(cells),
    }


def region_sentence(cells: list[dict[str, Any]]) -> str:
    """The map's summary, computed from its cells."""
    together = [c for c in cells if c["claim"] == "all_paper_claims"]
    if not together:
        return (
            "Where all the paper's claims hold together cannot be judged: the runs are shorter than "
            f"{MIN_TIMED_S:g} s, the time the convergence and steady-state claims need."
        )
    holds: dict[tuple[float, float], list[str]] = {}
    for c in together:
        if c["verdict"] == "holds":
            holds.setdefault((c["noise_rad"], c["band_rad"]), []).append(c["path"])
    both = sorted(k for k, v in holds.items() if set(v) == set(PATHS))
    if both:
        noises = sorted({n for n, _ in both})
        bands = sorted({b for _, b in both})
        return (
            f"All the paper's claims hold together on both paths in {len(both)} of {len(together) // len(PATHS)} cells "
            f"of the map: noise bounds {', '.join(f'{n:g}' for n in noises)} rad, bands "
            f"{', '.join(f'{b * 1e3:g}' for b in bands)} mrad (largest noise {noises[-1]:g} rad, smallest band "
            f"{bands[0] * 1e3:g} mrad)."
        )

    closest = closest_cell(cells)
    assert closest is not None  # `together` is not empty
    others = _claims_at(cells, closest)
    failing = sorted(others, key=lambda c: c["fraction"])[:2]
    why = "; ".join(f"{CLAIMS[c['claim']]} in {100 * c['fraction']:.0f} % of runs" for c in failing)
    return (
        "All the paper's claims hold together nowhere in the scanned region. Closest: noise bound "
        f"{closest['noise_rad']:g} rad, band {closest['band_rad'] * 1e3:g} mrad, {closest['path']}, where they hold "
        f"together in {100 * closest['fraction']:.0f} % of runs; there {why}."
    )


def _claims_at(cells: list[dict[str, Any]], cell: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's claims (each alone) in the map cell of ``cell``."""
    return [
        c
        for c in cells
        if c["noise_rad"] == cell["noise_rad"]
        and c["band_rad"] == cell["band_rad"]
        and c["path"] == cell["path"]
        and c["claim"] not in ("all_paper_claims", "steady_state_4_of_5")
    ]


def closest_cell(cells: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The map cell closest to all the paper's claims together (``None`` if the map judged none).

    Closest: the most runs with every claim; among equals, the highest mean fraction of the claims alone.
    """
    together = [c for c in cells if c["claim"] == "all_paper_claims"]
    if not together:
        return None

    def key(c: dict[str, Any]) -> tuple[float, float]:
        alone = [o["fraction"] for o in _claims_at(cells, c)]
        return (c["fraction"], float(np.mean(alone)) if alone else 0.0)

    best = max(together, key=key)
    out: dict[str, Any] = {k: best[k] for k in ("noise_rad", "band_rad", "path", "fraction", "verdict")}
    return out


def band_curves(records: list[dict[str, Any]], base_noise: float, bands: np.ndarray) -> list[dict[str, Any]]:
    """Each convergence claim's fraction against the band, and the bands where its verdict changes."""
    out = []
    for path in PATHS:
        for claim in (*BAND_CLAIMS, "all_paper_claims"):
            points = []
            for band in bands:
                values = [
                    o[claim]
                    for o in outcomes(records, float(band), noise_of(base_noise), path)
                    if o.get(claim) is not None
                ]
                if values:
                    points.append(
                        {"band_rad": float(band), **verdict_of(int(sum(bool(v) for v in values)), len(values))}
                    )
            changes = [
                {"from": a["verdict"], "to": b["verdict"], "between_rad": [a["band_rad"], b["band_rad"]]}
                for a, b in zip(points, points[1:])
                if a["verdict"] != b["verdict"]
            ]
            out.append({"path": path, "claim": claim, "points": points, "changes": changes})
    return out
