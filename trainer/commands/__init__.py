"""The `trainer` subcommands (fit, eval, predict, export, import): each module's `add_parser` and
`run(args)`, wiring the rooms below. Every room may be imported here; nothing imports this room but
`trainer.cli`."""
