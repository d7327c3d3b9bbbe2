"""Sub-commands for learning (train, report, reproduce, sweep); filled in by the learning engine."""


def add_commands(sub) -> None:
    return None
