"""The paper's figures, one module per room: :mod:`~swarm.figures.control` (Figs 12-15),
:mod:`~swarm.figures.vision` (Fig 16), :mod:`~swarm.figures.slam` (Figs 19-20).

Each has ``write_figures(out_dir, *, airframe, seed) -> list[Path]`` (registered in
:mod:`swarm.commands.figures`). Nothing is imported here.
"""
