"""The result of a design run: the design file with its provenance, and the summary table."""

import datetime
from pathlib import Path

import numpy as np
import yaml

from hinf_accel.design import desired_bandwidth
from hinf_accel.design_file import save_design
from parallel_platform.model import AXIS_NAMES


def save_result(path, result, created=None):
    """Write the design file (`hinf_accel.design_file.save_design`) plus provenance.

    The extra top-level ``provenance`` mapping (ignored by
    `hinf_accel.design_file.load_design`) records the data source, the
    experiment and plant settings, the spec, the tracking error of every
    round, the round of every stage and the measured cross-coupling.

    Returns
    -------
    dict
        The document written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    created = created or datetime.datetime.now(datetime.timezone.utc)
    dt = result.rounds[0].experiments.dt if result.rounds[0].experiments is not None else None
    document = save_design(path, [list(chain) for chain in result.stages], dt=dt,
                           created=created)
    coupling = result.cross_coupling
    document['provenance'] = {
        'tool': 'hinf_design (platform_apps.hinf_design)',
        'source': _plain(result.source),
        'spec': {'max_tracking_error': float(result.spec.max_tracking_error),
                 'band': [float(x) for x in result.spec.band],
                 'coherence_threshold': float(result.spec.coherence_threshold)},
        'satisfied': bool(result.satisfied),
        'verified': bool(result.verified),
        'rounds': [{'index': r.index,
                    'tracking_error': [None if not np.isfinite(e) else round(float(e), 5)
                                       for e in r.tracking_error],
                    'satisfied': [bool(s) for s in r.satisfied],
                    'failures': [f for f in r.failures]} for r in result.rounds],
        'stage_rounds': {name: list(rounds) for name, rounds in
                         zip(AXIS_NAMES, result.stage_rounds)},
        'cross_coupling_rms_ratio': (None if coupling is None else
                                     [[round(float(x), 4) for x in row]
                                      for row in coupling.rms_ratio]),
    }
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(document, stream, sort_keys=False, default_flow_style=None, width=99)
    return document


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def summary_rows(result):
    """Per-axis summary figures of the last stage of each axis (list of dict)."""
    rows = []
    last = result.rounds[-1]
    first = result.rounds[0]
    for axis, name in enumerate(AXIS_NAMES):
        chain = result.stages[axis]
        ident = first.identifications[axis]
        row = {'axis': name,
               'resonance': np.nan if ident is None else ident.parameters.natural_frequency,
               'damping': np.nan if ident is None else ident.parameters.damping_ratio,
               'fit': np.nan if ident is None else ident.fit_percent,
               'gamma': np.nan, 'sweep': np.nan, 'wt_crossing': np.nan, 'ws_bandwidth': np.nan,
               'desired_bandwidth': np.nan, 'stages': len(chain),
               'round': result.stage_rounds[axis][-1] if chain else None,
               'tracking_before': float(first.tracking_error[axis]),
               'tracking_after': (float(last.tracking_error[axis]) if result.verified
                                  else np.nan),
               'failure': next((r.failures[axis] for r in result.rounds
                                if r.failures[axis] is not None), None)}
        if chain:
            stage = chain[-1]
            row.update(gamma=stage.synthesis.gamma, sweep=stage.synthesis.sweep_norm,
                       wt_crossing=stage.complementary_weight.crossover_frequency(),
                       ws_bandwidth=stage.sensitivity_weight.bandwidth,
                       desired_bandwidth=desired_bandwidth(stage))
        rows.append(row)
    return rows


def summary_table(result):
    """The per-axis summary as plain text."""
    header = (f'{"axis":<6} {"wn [rad/s]":>10} {"zeta":>6} {"fit %":>6} {"gamma":>6} '
              f'{"J":>6} {"W_T=1":>8} {"W_S bw":>8} {"G_D bw":>7} {"round":>5} '
              f'{"track 0":>8} {"track end":>9}')
    lines = [header, '-' * len(header)]
    for row in summary_rows(result):
        lines.append(
            f'{row["axis"]:<6} {row["resonance"]:>10.1f} {row["damping"]:>6.3f} '
            f'{row["fit"]:>6.1f} {row["gamma"]:>6.3f} {row["sweep"]:>6.3f} '
            f'{row["wt_crossing"]:>8.1f} {row["ws_bandwidth"]:>8.1f} '
            f'{row["desired_bandwidth"]:>7.1f} '
            f'{"-" if row["round"] is None else row["round"]:>5} '
            f'{row["tracking_before"]:>8.3f} {row["tracking_after"]:>9.3f}')
        if row['failure']:
            lines.append(f'       {row["failure"]}')
    rounds = sum(any(d is not None for d in r.designs) for r in result.rounds)
    if not result.verified:
        verdict = (f'not verified ({rounds} design round(s); run again with the new '
                   'controller in the loop)')
    else:
        verdict = (f'{"met" if result.satisfied else "NOT met"} on every axis after '
                   f'{rounds} design round(s)')
    lines.append(f'spec: max |H - G_D| <= {result.spec.max_tracking_error:g} over '
                 f'{result.spec.band[0]:g}-{result.spec.band[1]:g} rad/s: {verdict}')
    return '\n'.join(lines)
