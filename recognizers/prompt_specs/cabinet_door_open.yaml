# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "cabinet" task.
version: 1
name: cabinet_door_open
description: The cabinet door is open (true) or closed (false).
subject: cabinet door
true_state: open
false_state: closed
articles: [the, this, that]
state_expressions:
  - [opening, closing]
  - [opened, shut]
wordings: [cupboard door, cabinet]
modifiers: [in the kitchen, of the shelf]
