"""Training FishDreamer: the paper's losses, a patch discriminator, a TOML config and a trainer.

``model.train.trainer.train(config)`` is the entry point; ``fishdreamer train CONFIG`` wraps it.
"""
