"""The configuration model: the settings tree with the paper's defaults (`schema`), the pydantic machinery under
it (`settings`), and the YAML presets (`presets/`)."""
