# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "microwave" task.
version: 1
name: microwave_door_open
description: The door of the microwave oven is open (true) or closed (false).
subject: microwave door
true_state: open
false_state: closed
articles: [the, this, that]
state_expressions:
  - [opening, closing]
  - [opened, shut]
wordings: [microwave oven, microwave]
modifiers: [in the kitchen, on the counter]
