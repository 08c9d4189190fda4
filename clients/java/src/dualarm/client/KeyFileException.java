package dualarm.client;

import java.io.IOException;

/** A key file that cannot be used; the message is one line and never contains key material. */
public final class KeyFileException extends IOException {
    private static final long serialVersionUID = 1L;

    KeyFileException(String message) {
        super(message);
    }
}
