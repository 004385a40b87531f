# Prompt spec (doc/RECOGNIZER_FORMAT.md): the paper's "handbag" task.
version: 1
name: handbag_open
description: The handbag is open (true) or closed (false).
subject: handbag
true_state: open
false_state: closed
articles: [the, this, that]
state_expressions:
  - [unzipped, zipped]
  - [opened, shut]
wordings: [bag, purse]
modifiers: [on the table, on the floor]
