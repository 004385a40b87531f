# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "water" task.
version: 1
name: water_running
description: Water is running from the faucet (true) or not (false).
subject: faucet
true_state: running
false_state: "no"
template: "{subject} with {state} water"
articles: [the, this, that]
state_expressions:
  - [flowing, no flowing]
  - [streaming, no streaming]
wordings: [tap, kitchen faucet]
modifiers: [in the sink, in the kitchen]
