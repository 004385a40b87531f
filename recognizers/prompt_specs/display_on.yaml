# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "display" task.
version: 1
name: display_on
description: The display is on (true) or off (false).
subject: display
true_state: "on"
false_state: "off"
template: "{subject} that is {state}"
articles: [the, this, that]
state_expressions:
  - [turned on, turned off]
  - [showing an image, black]
wordings: [monitor, screen]
modifiers: [in the office, in the room]
