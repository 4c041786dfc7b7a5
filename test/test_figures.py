"""Issue 35: figures a reader trusts — the README's figures as `reproduce --figures` writes them:
quantity and unit on every axis, the load step marked, the Kpf that ran in the title, the
measured Fig. 9 beside the design's. Each figure is caught as it is saved and read back."""
import pytest

from backlash_control.params import load_config
from backlash_control.tools import plots
from backlash_control.tools.workflows import reproduce, write_figures


@pytest.fixture(scope='module')
def figures(tmp_path_factory):
    """Every figure write_figures saves: file name -> the matplotlib figure."""
    saved = {}
    save = plots._save

    def keep(fig, path):
        saved[path.name] = fig
        return save(fig, path)
    plots._save = keep
    try:
        config = load_config()
        report, runs = reproduce(config)
        write_figures(config, report, runs, tmp_path_factory.mktemp('figures'))
    finally:
        plots._save = save
    return saved, report


def test_every_axis_says_its_quantity_and_unit(figures):
    saved, _ = figures
    assert {'design.png', 'fig09.png', 'fig09_measured.png', 'fig13.png', 'fig16.png'} <= \
        set(saved)
    for name, fig in saved.items():
        for ax in fig.axes:
            if not ax.axison:
                continue
            y = ax.get_ylabel()
            assert y and not y.startswith(('dB', 'rad/s', 'N*m')), (name, ax.get_title(), y)
            shared = ax.get_shared_x_axes().get_siblings(ax)
            assert ax.get_xlabel() or any(a.get_xlabel() for a in shared), (name, ax.get_title())


def test_the_responses_mark_the_load_step_and_name_the_kpf_that_ran(figures):
    saved, report = figures
    kpf = report['scenarios']['fig16']['Kpf']
    speed, torque = saved['fig16.png'].axes
    assert speed.get_title().endswith(f'Kpf = Kpf* = {kpf:.3f}')
    disturbance = 0.15 * 1e3            # ms, config/testbench.yaml's disturbance_time
    for ax in (speed, torque):
        assert any(abs(line.get_xdata()[0] - disturbance) < 0.2 for line in ax.get_lines()
                   if line.get_linestyle() == '-.'), ax.get_title()
    assert 'load step' in [t.get_text() for t in torque.texts]


def test_the_measured_fig9_is_drawn_beside_the_design_s(figures):
    saved, _ = figures
    bottom = saved['fig09_measured.png'].axes[1]
    labels = [line.get_label() for line in bottom.get_lines()]
    assert any(label.startswith('measured index') for label in labels)
    assert any(label.startswith('design Z(Kpf)') for label in labels)
