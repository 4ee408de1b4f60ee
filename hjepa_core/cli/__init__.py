"""The science commands of `hjepa`: collect, train, evaluate, models and `fit --csv`.

They run locally, without a server, and like all of `hjepa_core`, import nothing of the
service. The one entry point, `service.cli`, lists them beside the service's commands; each module
exposes `add_arguments(parser)` and `run(args) -> int | None` (`fit` holds the CSV fit only).
"""
