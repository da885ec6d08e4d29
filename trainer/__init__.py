"""The trainer: the SAPE on Depth Anything v2, in rooms by job. Lower rooms never import higher ones:

    model/       the network, its input and output shaping, and the official checkpoint layouts
    data/        datasets, readers, raw-input patterns and mixtures, depth files
    run/         one run: its config, folder guard, checkpoints and state, the model built from them
    scoring/     metrics, per-package figures, the loop that scores a model under depth patterns
    training/    the fit loop, losses, logs, bare fit's recipe        (never imports evaluation/)
    evaluation/  the eval protocol: data, splits and patterns, hold-out (never imports training/)
    export/      what leaves the trainer: official checkpoints, ONNX graphs, completed-depth bags
    commands/    `trainer fit | eval | predict | export | import`: arguments, and wiring the rooms

`errors.py` (the CLI's error type) is a leaf every room may import; `cli.py` is the console
script. tests/test_import_circles.py checks the direction. Old flat import paths
(`trainer.fit`, ...) still resolve: `trainer.moved`.
"""

from trainer import moved

moved.install()
