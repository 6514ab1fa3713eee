"""The study's table figures: every cell wide enough for its text."""


def test_table_figure_cells_are_wide_enough_for_their_text():
    import matplotlib

    matplotlib.use("Agg")
    from studyutils.study import plots

    rows = [["UR", "1000", "Ours, frames from elsewhere (k = 4)", "+7.044 [+6.348, +7.732]"],
            ["RM", "holes: sector", "GP", "-"]]
    fig = plots.table_figure(rows, ["set", "input", "method", "vs LiDiff (CD; holes: hole CD)"], col_width=1.0)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    table = fig.axes[0].tables[0]
    for cell in table.get_celld().values():
        assert cell.get_text().get_window_extent(renderer).width <= cell.get_window_extent(renderer).width, \
            cell.get_text().get_text()
    import matplotlib.pyplot as plt

    plt.close(fig)
