# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "light" task.
version: 1
name: light_on
description: The light is on (true) or off (false).
subject: light
true_state: "on"
false_state: "off"
template: "{subject} that is {state}"
articles: [the, this, that]
state_expressions:
  - [turned on, turned off]
  - [switched on, switched off]
wordings: [lamp, ceiling light]
modifiers: [in the room, in the house]
