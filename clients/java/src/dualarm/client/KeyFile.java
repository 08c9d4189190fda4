package dualarm.client;

import java.io.IOException;
import java.nio.file.Files;
import java.nio.file.NoSuchFileException;
import java.nio.file.Path;
import java.nio.file.attribute.BasicFileAttributes;
import java.nio.file.attribute.PosixFileAttributeView;
import java.nio.file.attribute.PosixFilePermission;
import java.util.Arrays;
import java.util.Set;

/**
 * A dualarm key file ({@code dualarm keygen --out FILE}): the per-arm HMAC keys of protocol 2
 * (and the status stream's key, which a controller does not use).
 *
 * <p>Grammar (docs/reference/protocol.md, <i>Key file</i>; the same files as the Python loader
 * {@code dualarm.service.keys.load_keys} accepts):
 * <pre>
 * file    = *line
 * line    = *blank [entry / comment] *blank (LF / CR LF / CR / end of file)
 * entry   = name 1*blank hex64
 * name    = "left" / "right" / "status"        ; lower case, each at most once
 * hex64   = 64 hex digits, either case         ; 32 bytes
 * comment = "#" *(printable ASCII / blank)     ; "#" the first non-blank character
 * blank   = SP / HTAB
 * </pre>
 * Any other byte (a control character, DEL, a byte of 0x80 or more, a UTF-8 byte-order
 * mark) makes the file invalid; a file with no key is invalid. Loading also refuses a key
 * that is one byte repeated or the key of another role.
 *
 * <p>Loading refuses a file that is not a regular file and, on a file system with POSIX
 * permissions, one that group or others may access ({@code chmod 600}). Where the file
 * system has no POSIX permissions (Windows) that check cannot be made: protect the file
 * with the system's access control lists. Errors are {@link KeyFileException}s with a
 * one-line message naming the file (and line) that never contains key material;
 * {@link #toString()} hides the keys.
 */
public final class KeyFile {
    /** Bytes of one key. */
    public static final int KEY_SIZE = 32;

    private static final String[] NAMES = {"left", "right", "status"};

    private final byte[] left;
    private final byte[] right;
    private final byte[] status;

    private KeyFile(byte[] left, byte[] right, byte[] status) {
        this.left = left;
        this.right = right;
        this.status = status;
    }

    /**
     * The key of {@code arm} from the key file at {@code path} (every line is checked).
     *
     * @throws KeyFileException if the file is missing, unreadable, not a regular file,
     *     accessible by group or others, malformed, or has no key for {@code arm}
     */
    public static byte[] load(Path path, Arm arm) throws KeyFileException {
        KeyFile kf = read(path);
        byte[] k = kf.key(arm);
        if (k == null) {
            throw new KeyFileException("the key file " + path + " has no key for the " + arm
                + " arm");
        }
        return k;
    }

    /**
     * Read and check a key file holding one or both arms' keys.
     *
     * @throws KeyFileException as {@link #load(Path, Arm)}, or if it holds no key at all
     */
    public static KeyFile read(Path path) throws KeyFileException {
        BasicFileAttributes attrs;
        try {
            attrs = Files.readAttributes(path, BasicFileAttributes.class);
        } catch (NoSuchFileException e) {
            throw new KeyFileException("cannot read the key file " + path
                + ": No such file or directory");
        } catch (IOException | SecurityException e) {
            throw new KeyFileException("cannot read the key file " + path + ": " + oneLine(e));
        }
        if (!attrs.isRegularFile()) {
            throw new KeyFileException("the key file " + path + " is not a regular file");
        }
        PosixFileAttributeView posix = Files.getFileAttributeView(path,
            PosixFileAttributeView.class);
        if (posix != null) {
            Set<PosixFilePermission> perms;
            try {
                perms = posix.readAttributes().permissions();
            } catch (IOException | SecurityException e) {
                throw new KeyFileException("cannot read the key file " + path + ": "
                    + oneLine(e));
            }
            int mode = mode(perms);
            if ((mode & 077) != 0) {
                throw new KeyFileException("the key file " + path + " is accessible by group or "
                    + "others (mode " + String.format("%04o", mode) + "); run `chmod 600 "
                    + path + "`");
            }
        }
        byte[] text;
        try {
            text = Files.readAllBytes(path);
        } catch (IOException | SecurityException e) {
            throw new KeyFileException("cannot read the key file " + path + ": " + oneLine(e));
        }
        KeyFile kf;
        try {
            kf = parse(text, path.toString());
        } finally {
            Arrays.fill(text, (byte) 0);
        }
        kf.checkSecret(path.toString());
        return kf;
    }

    /** Beyond the grammar, as the Python loader: keys that are no secret between roles. */
    private void checkSecret(String name) throws KeyFileException {
        byte[][] found = {left, right, status};
        for (int i = 0; i < NAMES.length; i++) {
            byte[] k = found[i];
            if (k == null) {
                continue;
            }
            boolean repeated = true;
            for (byte b : k) {
                repeated &= b == k[0];
            }
            if (repeated) {
                throw new KeyFileException("the " + NAMES[i] + " key of " + name
                    + " is one byte repeated: not a secret (make keys with `dualarm keygen`)");
            }
            for (int j = 0; j < i; j++) {
                if (found[j] != null && Arrays.equals(found[j], k)) {
                    throw new KeyFileException("the " + NAMES[i] + " key of " + name
                        + " is its " + NAMES[j] + " key: each role needs its own (one arm's "
                        + "controller could sign the other's joint states, a viewer with the "
                        + "status key an arm's)");
                }
            }
        }
    }

    /** Parse the bytes of a key file; {@code name} names it in errors. */
    static KeyFile parse(byte[] text, String name) throws KeyFileException {
        if (text.length >= 3 && (text[0] & 0xFF) == 0xEF && (text[1] & 0xFF) == 0xBB
                && (text[2] & 0xFF) == 0xBF) {
            throw new KeyFileException("the key file " + name + " starts with a UTF-8 "
                + "byte-order mark (bytes EF BB BF): save it as plain ASCII without one");
        }
        byte[][] found = new byte[3][];
        int lineNo = 0;
        int pos = 0;
        int n = text.length;
        while (pos < n) {
            int start = pos;
            while (pos < n && text[pos] != '\n' && text[pos] != '\r') {
                pos++;
            }
            int end = pos;
            if (pos < n) {
                if (text[pos] == '\r' && pos + 1 < n && text[pos + 1] == '\n') {
                    pos += 2;
                } else {
                    pos += 1;
                }
            }
            lineNo++;
            parseLine(text, start, end, lineNo, name, found);
        }
        if (found[0] == null && found[1] == null && found[2] == null) {
            throw new KeyFileException("the key file " + name + " holds no key");
        }
        return new KeyFile(found[0], found[1], found[2]);
    }

    private static void parseLine(byte[] text, int start, int end, int lineNo, String name,
                                  byte[][] found) throws KeyFileException {
        for (int i = start; i < end; i++) {
            int c = text[i] & 0xFF;
            if (!(c == '\t' || (c >= 0x20 && c <= 0x7E))) {
                throw new KeyFileException("key file " + name + ", line " + lineNo + ": byte 0x"
                    + String.format("%02X", c) + " is not allowed (ASCII text: printable "
                    + "characters, space, TAB, line breaks)");
            }
        }
        // fields separated by runs of blanks (SP, HTAB)
        int[] fs = new int[3];
        int[] fe = new int[3];
        int nf = 0;
        int i = start;
        while (i < end) {
            while (i < end && isBlank(text[i])) {
                i++;
            }
            if (i >= end) {
                break;
            }
            int s = i;
            while (i < end && !isBlank(text[i])) {
                i++;
            }
            if (nf < 3) {
                fs[nf] = s;
                fe[nf] = i;
            }
            nf++;
        }
        if (nf == 0 || text[fs[0]] == '#') {
            return;
        }
        int idx = -1;
        if (nf == 2) {
            for (int k = 0; k < NAMES.length; k++) {
                if (equalsAscii(text, fs[0], fe[0], NAMES[k])) {
                    idx = k;
                }
            }
        }
        if (idx < 0 || found[idx] != null) {
            throw new KeyFileException("key file " + name + ", line " + lineNo
                + ": expected `left HEX`, `right HEX` or `status HEX`, each at most once");
        }
        int len = fe[1] - fs[1];
        byte[] key = new byte[KEY_SIZE];
        boolean ok = len == 2 * KEY_SIZE;
        for (int k = 0; ok && k < KEY_SIZE; k++) {
            int hi = hexValue(text[fs[1] + 2 * k]);
            int lo = hexValue(text[fs[1] + 2 * k + 1]);
            if (hi < 0 || lo < 0) {
                ok = false;
            } else {
                key[k] = (byte) (hi << 4 | lo);
            }
        }
        if (!ok) {
            Arrays.fill(key, (byte) 0);
            throw new KeyFileException("key file " + name + ", line " + lineNo + ": expected "
                + KEY_SIZE + " bytes as " + 2 * KEY_SIZE + " hex digits");
        }
        found[idx] = key;
    }

    /** The blanks of the grammar: space and horizontal TAB. */
    private static boolean isBlank(byte b) {
        return b == ' ' || b == '\t';
    }

    private static int hexValue(byte b) {
        if (b >= '0' && b <= '9') {
            return b - '0';
        }
        if (b >= 'a' && b <= 'f') {
            return b - 'a' + 10;
        }
        if (b >= 'A' && b <= 'F') {
            return b - 'A' + 10;
        }
        return -1;
    }

    private static boolean equalsAscii(byte[] text, int s, int e, String word) {
        if (e - s != word.length()) {
            return false;
        }
        for (int i = 0; i < word.length(); i++) {
            if (text[s + i] != word.charAt(i)) {
                return false;
            }
        }
        return true;
    }

    private static int mode(Set<PosixFilePermission> p) {
        int m = 0;
        PosixFilePermission[] order = {
            PosixFilePermission.OWNER_READ, PosixFilePermission.OWNER_WRITE,
            PosixFilePermission.OWNER_EXECUTE, PosixFilePermission.GROUP_READ,
            PosixFilePermission.GROUP_WRITE, PosixFilePermission.GROUP_EXECUTE,
            PosixFilePermission.OTHERS_READ, PosixFilePermission.OTHERS_WRITE,
            PosixFilePermission.OTHERS_EXECUTE};
        for (int i = 0; i < order.length; i++) {
            if (p.contains(order[i])) {
                m |= 1 << (8 - i);
            }
        }
        return m;
    }

    private static String oneLine(Exception e) {
        String m = e.getMessage();
        if (m == null || m.isEmpty()) {
            m = e.getClass().getSimpleName();
        }
        return m.replace('\n', ' ').replace('\r', ' ');
    }

    /** A copy of the key of {@code arm}, or null if the file has none. */
    public byte[] key(Arm arm) {
        byte[] k = arm == Arm.LEFT ? left : right;
        return k == null ? null : k.clone();
    }

    /** A copy of the status stream's key (viewers; not used by a controller), or null. */
    public byte[] statusKey() {
        return status == null ? null : status.clone();
    }

    /** Which keys the file holds, never the keys. */
    @Override
    public String toString() {
        StringBuilder b = new StringBuilder("KeyFile(");
        byte[][] all = {left, right, status};
        String sep = "";
        for (int k = 0; k < all.length; k++) {
            if (all[k] != null) {
                b.append(sep).append(NAMES[k]);
                sep = ", ";
            }
        }
        return b.append(": hidden)").toString();
    }
}
