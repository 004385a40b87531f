# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "refrigerator" task.
version: 1
name: refrigerator_door_open
description: The refrigerator door is open (true) or closed (false).
subject: refrigerator door
true_state: open
false_state: closed
articles: [the, this, that]
state_expressions:
  - [opening, closing]
  - [opened, shut]
wordings: [fridge door, fridge]
modifiers: [in the kitchen, of the house]
