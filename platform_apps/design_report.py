"""PNG report of a design run: Figure 8 analogues, weights, closed-loop check, cross-coupling."""

from pathlib import Path

import numpy as np

from hinf_accel import identification, two_dof, weights
from hinf_accel.frequency import log_grid, response
from parallel_platform.model import AXIS_NAMES
from platform_apps.plotting import headless_pyplot

UNITS = ('m/s^2', 'm/s^2', 'm/s^2', 'rad/s^2', 'rad/s^2', 'rad/s^2')


def _model_response(ident, omega):
    """Identified model with its input delay, at ``omega``."""
    delay = ident.parameters.delay_samples * ident.dt
    return response(ident.model, omega) * np.exp(-1j * omega * delay)


def plot_figure8(ident, axis, path,
                 coherence_threshold=identification.DEFAULT_COHERENCE_THRESHOLD):
    """The seed's Figure 8 for one axis: Bode plot of the model over the H1 estimate.

    Parameters
    ----------
    ident : hinf_accel.identification.IdentificationResult
        Identification of the axis.
    axis : int
        Axis index (for the title).
    path : str or os.PathLike
        PNG file.
    coherence_threshold : float, optional
        Bins below it are drawn faint.
    """
    plt = headless_pyplot()
    spectral = ident.spectral
    omega = spectral.omega
    shown = (omega >= 1.0) & (omega <= 0.9 * np.pi / ident.dt)
    trusted = shown & (spectral.coherence >= coherence_threshold)
    faint = shown & ~trusted
    grid = log_grid(1.0, 0.9 * np.pi / ident.dt, 100)
    model = _model_response(ident, grid)
    figure, (magnitude, phase, coherence) = plt.subplots(
        3, 1, figsize=(7.0, 8.0), sharex=True, gridspec_kw={'height_ratios': [3, 2, 1]})
    for axes, values, model_values, label in (
            (magnitude, 20.0 * np.log10(np.abs(spectral.response) + 1e-12),
             20.0 * np.log10(np.abs(model)), 'gain [dB]'),
            (phase, np.degrees(np.unwrap(np.angle(spectral.response))),
             np.degrees(np.unwrap(np.angle(model))), 'phase [deg]')):
        axes.semilogx(omega[trusted], values[trusted], '.', color='C0', markersize=3,
                      label=f'measured (H1, coherence >= {coherence_threshold:g})')
        axes.semilogx(omega[faint], values[faint], '.', color='C0', alpha=0.2, markersize=2)
        axes.semilogx(grid, model_values, color='C1', label='third-order model with delay')
        axes.set_ylabel(label)
        axes.grid(True, which='both', alpha=0.3)
    p = ident.parameters
    magnitude.set_title(
        f'Figure 8 analogue, {AXIS_NAMES[axis]}: K = {p.gain:.3f}, wn = '
        f'{p.natural_frequency:.1f} rad/s, zeta = {p.damping_ratio:.3f}, T = '
        f'{1e3 * p.lag_time_constant:.1f} ms, delay {p.delay_samples} samples, '
        f'validation fit {ident.fit_percent:.1f} %', fontsize=8)
    magnitude.axvline(p.natural_frequency, color='C1', linestyle=':')
    magnitude.legend(loc='lower left', fontsize=8)
    coherence.semilogx(omega[shown], spectral.coherence[shown], color='C2')
    coherence.axhline(coherence_threshold, color='k', linestyle=':', linewidth=0.8)
    coherence.set_ylim(0.0, 1.05)
    coherence.set_ylabel('coherence')
    coherence.set_xlabel('frequency [rad/s]')
    coherence.grid(True, which='both', alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_weights(designs, path):
    """``|W_T|`` over the measured relative model error, and ``1 / |W_S|``, per axis.

    Parameters
    ----------
    designs : sequence of hinf_accel.design.AxisDesign or None
        First-round design per axis.
    path : str or os.PathLike
        PNG file.
    """
    plt = headless_pyplot()
    figure, grid_axes = plt.subplots(2, 3, figsize=(13.0, 7.5), sharex=True)
    for axis, (axes, stage) in enumerate(zip(grid_axes.ravel(), designs)):
        axes.set_title(AXIS_NAMES[axis], fontsize=9)
        axes.grid(True, which='both', alpha=0.3)
        if stage is None:
            axes.text(0.5, 0.5, 'no design', ha='center', transform=axes.transAxes)
            continue
        w_t = stage.complementary_weight
        omega, error, sigma = identification.relative_error(
            stage.identification, weights.WEIGHT_COHERENCE_THRESHOLD)
        bound = weights.error_bound(error, sigma, w_t.margin, w_t.confidence)
        grid = log_grid(1.0, w_t.pole_frequency, 100)
        axes.loglog(omega, error, '.', markersize=2, color='C0', label='|G/G_m - 1| measured')
        axes.loglog(omega, bound, '-', linewidth=0.6, color='C0', alpha=0.5,
                    label='x margin + random error')
        axes.loglog(grid, np.abs(response(w_t.transfer_function(), grid)), color='C3',
                    label=f'|W_T| (=1 at {w_t.crossover_frequency():.0f} rad/s)')
        w_s = stage.sensitivity_weight
        axes.loglog(grid, 1.0 / np.abs(response(w_s.transfer_function(), grid)), color='C2',
                    label=f'1/|W_S| (wb {w_s.bandwidth:.0f} rad/s)')
        axes.axvline(w_t.band_edge, color='k', linestyle=':', linewidth=0.8)
        axes.set_ylim(1e-3, 1e2)
        axes.legend(fontsize=6, loc='upper left')
        axes.set_title(f'{AXIS_NAMES[axis]}: gamma {stage.synthesis.gamma:.3f}, '
                       f'J {stage.synthesis.sweep_norm:.3f}', fontsize=9)
    for axes in grid_axes[1]:
        axes.set_xlabel('frequency [rad/s]')
    figure.suptitle('Weights from the data: W_T over the measured model error, and 1/W_S '
                    '(dotted: edge of the coherent band)', fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_closed_loop(result, path):
    """Measured response ``|H1|`` per axis, first and last round, against ``|G_D|``.

    Parameters
    ----------
    result : hinf_accel.iteration.IterationResult
        Design run.
    path : str or os.PathLike
        PNG file.
    """
    plt = headless_pyplot()
    figure, grid_axes = plt.subplots(2, 3, figsize=(13.0, 7.5), sharex=True, sharey=True)
    bandwidths = result.desired_bandwidths()
    grid = log_grid(1.0, 1000.0, 100)
    for axis, axes in enumerate(grid_axes.ravel()):
        desired = two_dof.desired_response(bandwidths[axis])
        axes.loglog(grid, np.abs(response(desired, grid)), 'k--',
                    label=f'G_D ({bandwidths[axis]:.0f} rad/s)')
        chain = result.stages[axis]
        if chain:
            nominal = chain[0].controller.reference_response(chain[0].identification.model)
            axes.loglog(grid, np.abs(response(nominal, grid)), color='C7', linewidth=0.8,
                        label='nominal (model, stage 1)')
        shown = [(result.rounds[0], 'C0')]
        if len(result.rounds) > 1:
            shown.append((result.rounds[-1], 'C1'))
        for round_result, color in shown:
            spectral = round_result.spectra[axis]
            if spectral is None:
                continue
            keep = ((spectral.coherence >= result.spec.coherence_threshold)
                    & (spectral.omega >= 1.0) & (spectral.omega <= 1000.0))
            label = ('dynamic control alone' if round_result.index == 0
                     else f'with feedback (round {round_result.index})')
            error = round_result.tracking_error[axis]
            if np.isfinite(error):
                label += f': err {error:.2f}'
            axes.loglog(spectral.omega[keep], np.abs(spectral.response[keep]), '.',
                        markersize=2, color=color, label=label)
        axes.axvspan(*result.spec.band, color='C2', alpha=0.06)
        axes.set_ylim(1e-2, 10.0)
        axes.grid(True, which='both', alpha=0.3)
        axes.legend(fontsize=6, loc='lower left')
        axes.set_title(AXIS_NAMES[axis], fontsize=9)
    for axes in grid_axes[1]:
        axes.set_xlabel('frequency [rad/s]')
    figure.suptitle('Closed-loop check: reference -> measured acceleration (err: max |H - G_D| '
                    f'over the shaded band, spec {result.spec.max_tracking_error:g})',
                    fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_cross_coupling(coupling, path):
    """RMS response of every axis to single-axis excitation, relative to the excited axis."""
    plt = headless_pyplot()
    figure, axes = plt.subplots(figsize=(6.5, 5.5))
    image = axes.imshow(100.0 * coupling.rms_ratio, cmap='viridis', vmin=0.0, vmax=100.0)
    for row in range(coupling.rms_ratio.shape[0]):
        for column in range(coupling.rms_ratio.shape[1]):
            value = 100.0 * coupling.rms_ratio[row, column]
            axes.text(column, row, f'{value:.0f}' if value < 999 else '>999', ha='center',
                      va='center', color='w' if value < 60 else 'k', fontsize=8)
    axes.set_xticks(range(6), AXIS_NAMES)
    axes.set_yticks(range(6), AXIS_NAMES)
    axes.set_xlabel('excited axis')
    axes.set_ylabel('responding axis')
    axes.set_title('Cross-coupling: RMS(response) / RMS(excited axis) [%]\n'
                   '(m/s^2 and rad/s^2 mixed, as measured)', fontsize=9)
    figure.colorbar(image, ax=axes, label='%')
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def write_report(result, folder):
    """Write every plot of a design run; return the paths written.

    Files: ``figure8_<axis>.png`` (round 0 identification per axis),
    ``weights.png``, ``closed_loop.png`` and, when measured,
    ``cross_coupling.png``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for axis, ident in enumerate(result.rounds[0].identifications):
        if ident is None:
            continue
        path = folder / f'figure8_{AXIS_NAMES[axis]}.png'
        plot_figure8(ident, axis, path)
        paths.append(path)
    path = folder / 'weights.png'
    plot_weights([chain[0] if chain else None for chain in result.stages], path)
    paths.append(path)
    path = folder / 'closed_loop.png'
    plot_closed_loop(result, path)
    paths.append(path)
    if result.cross_coupling is not None:
        path = folder / 'cross_coupling.png'
        plot_cross_coupling(result.cross_coupling, path)
        paths.append(path)
    return paths
