"""One module per ``lfo`` command (and DVC stage): each parses its own options
(``COMMAND``, lfo/pipeline/command.py), reads params and inputs, calls the pure package
function, writes its outputs atomically and records an MLflow run.  A stage's script
calls its command module's ``main`` directly and its DVC deps list that module's import
closure, so editing one command (its options too) re-runs only its stage."""
