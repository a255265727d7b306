-- Facts about how the stored rows were made, by name. `fit_group_rule`: the scene fields a
-- fit group leaves out (dem::fields, `fit_group: false`), when `results.group_key` was last
-- made; a build whose rule differs makes every key again at start-up
-- (server/src/store/group_keys.rs).
CREATE TABLE store_meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
