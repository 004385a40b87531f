# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "room door" task.
version: 1
name: room_door_open
description: The door of the room is open (true) or closed (false).
subject: door
true_state: open
false_state: closed
articles: [the, this, that]
state_expressions:
  - [opening, closing]
  - [opened, shut]
wordings: [entrance, doorway]
modifiers: [of the room, of the house]
