package dualarm.client;

import java.nio.file.Paths;
import java.security.MessageDigest;

/**
 * Load each key file given and print one line per file: {@code OK LEFT RIGHT STATUS} with
 * the SHA-256 of each key (or {@code -}), or {@code ERR message}. For the differential test of
 * the key file grammar against the Python loader; the keys themselves are never printed.
 *
 * <p>Usage: {@code java -cp build dualarm.client.KeyCheck FILE...}
 */
public final class KeyCheck {
    private KeyCheck() {
    }

    public static void main(String[] args) throws Exception {
        for (String a : args) {
            try {
                KeyFile kf = KeyFile.read(Paths.get(a));
                System.out.println("OK " + digest(kf.key(Arm.LEFT)) + " "
                    + digest(kf.key(Arm.RIGHT)) + " " + digest(kf.statusKey()));
            } catch (KeyFileException e) {
                System.out.println("ERR " + e.getMessage());
            }
        }
    }

    static String digest(byte[] k) throws Exception {
        if (k == null) {
            return "-";
        }
        return TestCodec.hex(MessageDigest.getInstance("SHA-256").digest(k));
    }
}
