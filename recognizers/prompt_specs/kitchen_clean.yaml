# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "kitchen clean" task.
version: 1
name: kitchen_clean
description: The kitchen is clean (true) or messy (false).
subject: kitchen
true_state: clean
false_state: messy
articles: [the, this, that]
state_expressions:
  - [tidy, cluttered]
  - [neat, dirty]
wordings: [kitchen counter, sink]
modifiers: [of the house, in the apartment]
