-- Who submitted each job: the client user of its token (docs/api.md, "Tokens"), who
-- alone may cancel it. The jobs stored before owners existed, and every job of a
-- coordinator without client tokens, belong to the user 'default' (--client-token).
ALTER TABLE jobs ADD COLUMN owner TEXT NOT NULL DEFAULT 'default';
