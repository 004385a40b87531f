# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "elevator" task.
version: 1
name: elevator_door_open
description: The elevator door is open (true) or closed (false).
subject: elevator door
true_state: open
false_state: closed
articles: [the, this, that]
state_expressions:
  - [opening, closing]
  - [opened, shut]
wordings: [elevator, lift door]
modifiers: [in the building, of the elevator hall]
