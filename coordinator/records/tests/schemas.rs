//! The record files' reference in `docs/schemas/` is generated from the types that write and
//! read them; this test fails when the two differ. To regenerate after changing a record type:
//! `QUADFLEET_WRITE_SCHEMAS=1 cargo test -p records --test schemas`.

use std::path::Path;

#[test]
fn shipped_schemas_are_the_ones_the_types_generate() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/schemas");
    let write = std::env::var_os("QUADFLEET_WRITE_SCHEMAS").is_some();
    for (file, schema) in records::schemas() {
        let path = dir.join(file);
        let generated = serde_json::to_string_pretty(&schema).expect("schema encodes") + "\n";
        if write {
            std::fs::create_dir_all(&dir).expect("docs/schemas");
            std::fs::write(&path, &generated).expect("write schema");
            continue;
        }
        let shipped = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            shipped == generated,
            "{} is not what the record types generate; regenerate it with \
             QUADFLEET_WRITE_SCHEMAS=1 cargo test -p records --test schemas",
            path.display()
        );
    }
}
