"""What leaves the trainer: the official checkpoint layout, one ONNX graph, completed depth as a bag.
Imports the model, data, run and evaluation rooms, never training or the commands. The old module
`trainer.export`'s names still resolve, lazily (`trainer.moved`)."""


def __getattr__(name: str):
    from trainer.moved import old_attr

    return old_attr(__name__, name)
