"""Sharing datasets through a Hugging Face hub: push, hash-verified pull (:mod:`.hub`) and the dataset card
(:mod:`.card`)."""
