// Included by a page of its own (the scope, the twin): its STOP button and keys (stop.js).

import { installStopPage } from "./stop.js";

installStopPage();
