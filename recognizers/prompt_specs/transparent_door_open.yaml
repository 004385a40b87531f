# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "transparent door" task.
version: 1
name: transparent_door_open
description: The transparent (glass) door is open (true) or closed (false).
subject: transparent door
true_state: open
false_state: closed
articles: [the, this, that]
state_expressions:
  - [opening, closing]
  - [opened, shut]
wordings: [glass door, sliding glass door]
modifiers: [of the building, of the office]
